"""Reading rosbag2 bags (MCAP or SQLite3) and bare MCAP files, with checks and ``--salvage``.

Pure Python (rosbags + numpy), no rclpy. Every failure is a :class:`msg_defs.errors.BagError`
whose text names the file, says what is wrong, says how many messages could still be read and
suggests ``--salvage``. With ``salvage=True`` a damaged MCAP bag is read by
:func:`bags.mcapscan.scan_mcap` instead: every intact chunk is recovered and
:attr:`Bag.salvage` says what was lost.

Topic names in bags are usually absolute (``/rpm/joint_states``, as rosbag2 records them);
the contract names in :mod:`msg_defs.topics` are relative. :func:`contract_topics` maps one
onto the other, optionally under a namespace.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Iterable, Iterator, NamedTuple, Sequence

from msg_defs.errors import BagError
from msg_defs.topics import JOINT_STATES, TOPIC_TYPES

from bags.mcapscan import ChunkRef, ScanResult, Unsupported, chunk_messages, chunk_plan, \
    scan_mcap

__all__ = ['RawMessage', 'TopicInfo', 'SalvageReport', 'Bag', 'open_bag', 'norm_topic',
           'contract_topics', 'check_contract', 'require_topic', 'jazzy_typestore',
           'parse_remaps']

SALVAGE_HINT = 'rerun with --salvage to recover the intact part'


class RawMessage(NamedTuple):
    """One serialized message: topic as stored, type, log time (ns) and CDR bytes."""

    topic: str
    msgtype: str
    log_ns: int
    data: bytes


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a bag, as stored (names are not normalised)."""

    name: str
    msgtype: str
    count: int
    msgdef: str = ''
    msgdef_format: str = 'ros2msg'
    digest: str = ''
    qos: tuple[Any, ...] = ()     #: rosbags ``Qos`` tuples, the offered QoS profiles


@dataclass(frozen=True)
class SalvageReport:
    """What ``--salvage`` recovered and what it could not."""

    files: tuple[str, ...]
    messages: int
    chunks_ok: int
    chunks_bad: int
    bytes_unread: int
    complete: bool
    problems: tuple[str, ...]

    def summary(self) -> str:
        state = 'finalised' if self.complete else 'NOT finalised'
        lost = f', {self.bytes_unread} trailing bytes unreadable' if self.bytes_unread else ''
        return (f'salvaged {self.messages} messages from {self.chunks_ok} intact chunks '
                f'({self.chunks_bad} damaged chunks skipped{lost}; file {state})')


_JAZZY: Any = None


def jazzy_typestore(*, fresh: bool = True) -> Any:
    """A rosbags typestore with the ROS 2 Jazzy message types (common_interfaces).

    ``fresh=False`` returns a shared instance (building one takes ~0.1 s); never register
    types into the shared one.
    """
    global _JAZZY
    from rosbags.typesys import Stores, get_typestore

    if fresh:
        return get_typestore(Stores.ROS2_JAZZY)
    if _JAZZY is None:
        _JAZZY = get_typestore(Stores.ROS2_JAZZY)
    return _JAZZY


def norm_topic(name: str) -> str:
    """Topic name without the leading slash, for comparison with contract names."""
    return name.lstrip('/')


def parse_remaps(items: Sequence[str]) -> dict[str, str]:
    """``['a:=b', ...]`` -> ``{norm(a): b}``; raises :class:`BagError` for a malformed item."""
    out: dict[str, str] = {}
    for item in items:
        src, sep, dst = item.partition(':=')
        if not sep or not src or not dst:
            msg = f'remap {item!r} is not of the form from:=to'
            raise BagError(msg)
        out[norm_topic(src)] = dst
    return out


class Bag:
    """An open bag. Use :func:`open_bag`; close it (or use ``with``) when done."""

    def __init__(self, path: Path, topics: dict[str, TopicInfo], *, storage: str,
                 start_ns: int, end_ns: int, files: Sequence[Path],
                 reader: Any = None, scanned: list[RawMessage] | None = None,
                 salvage: SalvageReport | None = None) -> None:
        self.path = path
        self.topics = topics
        self.storage = storage
        self.start_ns = start_ns
        self.end_ns = end_ns
        self.files = list(files)
        self.salvage = salvage
        self._reader = reader
        self._scanned = scanned
        self._typestore: Any = None
        #: read a sound single-file MCAP bag chunk by chunk here instead of through rosbags
        #: (same messages in the same order, ~5x less time per message); the tests compare
        #: both paths
        self.fast_read = True
        self._plan: tuple[list[ChunkRef], dict[int, tuple[str, str]]] | None | bool = False

    # -- lifecycle ------------------------------------------------------------------------
    def close(self) -> None:
        if self._reader is not None:
            self._reader.close()
            self._reader = None

    def __enter__(self) -> Bag:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    # -- content ----------------------------------------------------------------------------
    @property
    def message_count(self) -> int:
        return sum(t.count for t in self.topics.values())

    @property
    def duration_ns(self) -> int:
        return max(0, self.end_ns - self.start_ns) if self.message_count else 0

    def topic(self, name: str) -> TopicInfo | None:
        """The stored topic whose normalised name equals ``norm_topic(name)``."""
        key = norm_topic(name)
        for t in self.topics.values():
            if norm_topic(t.name) == key:
                return t
        return None

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[RawMessage]:
        """Messages in log-time order, optionally only those on ``topics`` (stored names).

        Raises :class:`BagError` (naming the file, the count read so far and ``--salvage``)
        when the storage turns out to be damaged part-way.
        """
        wanted = None if topics is None else set(topics)
        if self._scanned is not None:
            for m in self._scanned:
                if wanted is None or m.topic in wanted:
                    yield m
            return
        plan = self._fast_plan() if self.fast_read else None
        if plan is not None:
            yield from self._fast_messages(plan, wanted)
            return
        from rosbags.rosbag2 import ReaderError

        conns = [c for c in self._reader.connections
                 if wanted is None or c.topic in wanted]
        if not conns:
            return
        n = 0
        try:
            for conn, t, data in self._reader.messages(connections=conns):
                n += 1
                yield RawMessage(conn.topic, conn.msgtype, int(t), bytes(data))
        except (ReaderError, ValueError, KeyError, OSError, EOFError) as exc:
            raise _damaged(self.path, f'reading failed after {n} messages: {exc}',
                           self.files) from exc

    def _fast_plan(self) -> tuple[list[ChunkRef], dict[int, tuple[str, str]]] | None:
        """The chunks and channel id -> (topic, type) of a bag :meth:`_fast_messages` can read
        as rosbags would, or None (then rosbags reads it)."""
        if self._plan is not False:
            return self._plan  # type: ignore[return-value]
        self._plan = None
        if self.storage != 'mcap' or len(self.files) != 1 or self.files[0].suffix != '.mcap':
            return None
        try:
            chunks, channels, _ = chunk_plan(self.files[0])
        except (Unsupported, OSError, ValueError, UnicodeDecodeError):
            return None
        cmap: dict[int, tuple[str, str]] = {}
        for cid, ch in channels.items():
            t = self.topics.get(ch.topic)
            if t is None:
                return None
            cmap[cid] = (ch.topic, t.msgtype)
        seen = {topic for topic, _ in cmap.values()}
        if any(t.count and t.name not in seen for t in self.topics.values()):
            return None
        self._plan = (chunks, cmap)
        return self._plan

    def _fast_messages(self, plan: tuple[list[ChunkRef], dict[int, tuple[str, str]]],
                       wanted: set[str] | None) -> Iterator[RawMessage]:
        chunks, cmap = plan
        cids = cmap if wanted is None else {c: tt for c, tt in cmap.items() if tt[0] in wanted}
        if not cids:
            return
        n = 0
        try:
            with open(self.files[0], 'rb') as f:
                for c in chunks:
                    msgs = chunk_messages(f, c, cids, RawMessage)
                    n += len(msgs)
                    yield from msgs
        except Exception as exc:  # noqa: BLE001 - _Bad, zstd, struct and OS errors alike
            raise _damaged(self.path, f'reading failed after {n} messages: {exc}',
                           self.files) from exc

    @property
    def typestore(self) -> Any:
        """Jazzy typestore, plus any non-standard type whose definition the bag carries."""
        if self._typestore is None:
            from rosbags.typesys import get_types_from_idl, get_types_from_msg

            ts = jazzy_typestore(fresh=False)
            extra: dict[str, Any] = {}
            for t in self.topics.values():
                if t.msgtype in ts.fielddefs or not t.msgdef:
                    continue
                try:
                    if t.msgdef_format == 'ros2msg':
                        extra.update(get_types_from_msg(t.msgdef, t.msgtype))
                    else:
                        extra.update(get_types_from_idl(t.msgdef))
                except Exception:  # noqa: BLE001 - an undecodable extra type is not fatal
                    continue
            if extra:
                ts = jazzy_typestore()
                ts.register(extra)
            self._typestore = ts
        return self._typestore

    def decode(self, m: RawMessage) -> Any:
        """Deserialize one message with :attr:`typestore` (BagError when impossible)."""
        try:
            return self.typestore.deserialize_cdr(m.data, m.msgtype)
        except Exception as exc:  # noqa: BLE001 - rosbags raises several types here
            msg = (f'{self.path}: cannot decode a {m.msgtype} message on {m.topic} at '
                   f'log time {m.log_ns} ns: {exc}')
            raise BagError(msg) from exc


def _storage_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    if path.is_dir():
        return sorted([*path.glob('*.mcap'), *path.glob('*.db3')])
    return []


def _damaged(path: Path, what: str, files: Sequence[Path] | None = None) -> BagError:
    """A BagError saying what is wrong and how many messages a salvage would recover."""
    files = list(files) if files is not None else _storage_files(path)
    if not files:
        msg = f'{path}: {what}; no MCAP file found, so nothing can be read (0 messages)'
        return BagError(msg)
    total = 0
    chunks = 0
    first = ''
    for f in files:
        if f.suffix != '.mcap':
            continue
        try:
            res = scan_mcap(f)
        except OSError:
            continue
        total += len(res.messages)
        chunks += res.chunks_ok
        if res.problems and not first:
            first = f' ({f.name}: {res.problems[0]})'
    msg = (f'{path}: {what}{first}. {total} messages in {chunks} intact chunks could be read; '
           f'{SALVAGE_HINT}')
    return BagError(msg)


def _qos_from_meta(meta: dict[str, str]) -> tuple[Any, ...]:
    text = meta.get('offered_qos_profiles', '')
    if not text:
        return ()
    try:
        from rosbags.rosbag2.metadata import parse_qos
        from ruamel.yaml import YAML

        return tuple(parse_qos(YAML(typ='safe').load(text) or []))
    except Exception:  # noqa: BLE001 - QoS is informative; a bad entry must not stop a salvage
        return ()


def _open_normal(path: Path) -> Bag:
    from rosbags.rosbag2 import Reader, ReaderError

    if path.is_dir() and not (path / 'metadata.yaml').exists():
        raise _damaged(path, 'metadata.yaml is missing, so the recording was not finalised '
                             '(recorder killed?)')
    try:
        reader = Reader(path)
        reader.open()
    except (ReaderError, FileNotFoundError, OSError, ValueError, KeyError, EOFError) as exc:
        raise _damaged(path, f'cannot be opened ({_reason(exc)})') from exc
    topics: dict[str, TopicInfo] = {}
    for c in reader.connections:
        fmt = 'ros2msg' if c.msgdef.format.name == 'MSG' else 'ros2idl'
        prev = topics.get(c.topic)
        if prev is not None and prev.msgtype != c.msgtype:
            reader.close()
            msg = (f'{path}: topic {c.topic!r} is stored with two types, {prev.msgtype!r} '
                   f'and {c.msgtype!r}')
            raise BagError(msg)
        qos = tuple(getattr(c.ext, 'offered_qos_profiles', ()) or ())
        count = c.msgcount + (prev.count if prev else 0)
        topics[c.topic] = TopicInfo(c.topic, c.msgtype, count, c.msgdef.data, fmt, c.digest,
                                    qos or (prev.qos if prev else ()))
    storage = 'mcap'
    files = _storage_files(path)
    if path.is_dir():
        import yaml

        try:
            meta = yaml.safe_load((path / 'metadata.yaml').read_text())
            storage = meta['rosbag2_bagfile_information']['storage_identifier']
        except Exception:  # noqa: BLE001 - rosbags already validated the file
            pass
    elif path.suffix == '.db3':
        storage = 'sqlite3'
    count = sum(t.count for t in topics.values())
    start = int(reader.start_time) if count else 0
    end = int(reader.end_time) - 1 if count else 0
    return Bag(path, topics, storage=storage, start_ns=start, end_ns=end, files=files,
               reader=reader)


def _reason(exc: BaseException) -> str:
    text = str(exc)
    if 'end magic' in text or 'footer' in text.lower() or 'Truncated' in text:
        return f'the MCAP file is truncated or has no footer: {text}'
    return text or type(exc).__name__


def _open_salvage(path: Path) -> Bag:
    files = [f for f in _storage_files(path) if f.suffix == '.mcap']
    if not files:
        msg = f'{path}: no MCAP file to salvage (0 messages)'
        raise BagError(msg)
    msgs: list[RawMessage] = []
    topics: dict[str, TopicInfo] = {}
    counts: dict[str, int] = {}
    problems: list[str] = []
    ok = bad = unread = 0
    complete = True
    for f in files:
        res: ScanResult = scan_mcap(f)
        ok += res.chunks_ok
        bad += res.chunks_bad
        unread += res.bytes_unread
        complete = complete and res.complete
        problems += [f'{f.name}: {p}' for p in res.problems]
        for m in res.messages:
            ch = res.channels[m.channel_id]
            sch = res.schemas.get(ch.schema_id)
            mtype = sch.name if sch else ''
            if ch.topic not in topics:
                topics[ch.topic] = TopicInfo(
                    ch.topic, mtype, 0, sch.data.decode(errors='replace') if sch else '',
                    sch.encoding if sch else 'ros2msg', '', _qos_from_meta(ch.metadata))
            msgs.append(RawMessage(ch.topic, mtype, m.log_time, m.data))
            counts[ch.topic] = counts.get(ch.topic, 0) + 1
        for ch in res.channels.values():   # topics without surviving messages still listed
            if ch.topic not in topics:
                sch = res.schemas.get(ch.schema_id)
                topics[ch.topic] = TopicInfo(ch.topic, sch.name if sch else '', 0,
                                             sch.data.decode(errors='replace') if sch else '',
                                             sch.encoding if sch else 'ros2msg', '',
                                             _qos_from_meta(ch.metadata))
    msgs.sort(key=lambda m: m.log_ns)
    topics = {k: TopicInfo(v.name, v.msgtype, counts.get(k, 0), v.msgdef, v.msgdef_format,
                           v.digest, v.qos) for k, v in topics.items()}
    report = SalvageReport(tuple(str(f) for f in files), len(msgs), ok, bad, unread, complete,
                           tuple(problems))
    start = msgs[0].log_ns if msgs else 0
    end = msgs[-1].log_ns if msgs else 0
    return Bag(path, topics, storage='mcap', start_ns=start, end_ns=end, files=files,
               scanned=msgs, salvage=report)


def open_bag(path: str | Path, *, salvage: bool = False) -> Bag:
    """Open a rosbag2 directory, a ``.mcap`` file or a ``.db3`` file.

    Parameters
    ----------
    path : str or Path
        The bag directory (with ``metadata.yaml``) or a single storage file.
    salvage : bool
        When the bag cannot be read normally, recover every intact MCAP chunk instead of
        failing; :attr:`Bag.salvage` then reports what was recovered and lost. A sound bag is
        read normally either way (``Bag.salvage`` is None).
    """
    path = Path(path)
    if not path.exists():
        msg = f'{path}: no such bag (0 messages)'
        raise BagError(msg)
    try:
        bag = _open_normal(path)
    except BagError:
        if not salvage:
            raise
        return _open_salvage(path)
    if salvage and bag.storage == 'mcap':
        # The summary may be intact while a chunk in the middle is not: verify by a scan.
        bad = sum(scan_mcap(f).chunks_bad for f in bag.files if f.suffix == '.mcap')
        if bad:
            bag.close()
            return _open_salvage(path)
    return bag


# -- the contract -------------------------------------------------------------------------
def contract_topics(bag: Bag, namespace: str | None = None) -> dict[str, TopicInfo]:
    """Contract topic name (relative) -> the bag's topic carrying it.

    With ``namespace`` (e.g. ``'robot1'``), ``/robot1/rpm/joint_states`` is the match for
    ``rpm/joint_states``. Without it, the un-namespaced name is used, or, when the bag has
    none, a single namespaced ``.../rpm/joint_states`` decides the namespace for all topics.
    """
    if namespace is None:
        if bag.topic(JOINT_STATES) is None:
            cands = [t.name for t in bag.topics.values()
                     if norm_topic(t.name).endswith('/' + JOINT_STATES)]
            if len(cands) == 1:
                namespace = norm_topic(cands[0])[:-len(JOINT_STATES) - 1]
    prefix = f'{namespace.strip("/")}/' if namespace and namespace.strip('/') else ''
    out: dict[str, TopicInfo] = {}
    for name in TOPIC_TYPES:
        want = name if name.startswith('/') else prefix + name
        t = bag.topic(want)
        if t is not None:
            out[name] = t
    return out


def check_contract(bag: Bag, namespace: str | None = None) -> dict[str, TopicInfo]:
    """Refuse a bag that carries a contract topic with the wrong type; return the mapping."""
    found = contract_topics(bag, namespace)
    for name, t in found.items():
        want = TOPIC_TYPES[name]
        if t.msgtype != want:
            msg = (f'{bag.path}: topic {t.name!r} has type {t.msgtype!r}, but the contract '
                   f'requires {want!r}; refusing the bag')
            raise BagError(msg)
    return found


def require_topic(bag: Bag, name: str = JOINT_STATES, namespace: str | None = None
                  ) -> TopicInfo:
    """The bag's topic for contract topic ``name`` (type-checked), or BagError."""
    found = check_contract(bag, namespace)
    t = found.get(name)
    if t is None:
        have = ', '.join(f'{x.name} ({x.msgtype})' for x in bag.topics.values()) or 'none'
        msg = (f'{bag.path}: no {name!r} topic of type {TOPIC_TYPES[name]!r} in the bag '
               f'(topics: {have})')
        raise BagError(msg)
    if t.count == 0:
        msg = f'{bag.path}: topic {t.name!r} has no messages'
        raise BagError(msg)
    return t
