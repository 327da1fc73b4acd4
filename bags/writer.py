"""Writing rosbag2 bags: MCAP storage, ``metadata.yaml`` version 9, time-bounded chunks.

A thin layer over ``rosbags.rosbag2.Writer`` that adds what a crash-tolerant recorder needs:

* the pending chunk is closed and the file flushed to the OS every ``chunk_seconds`` (0.5 s by
  default), so a SIGKILL loses at most that much data plus what was still queued, and
  :func:`bags.mcapscan.scan_mcap` recovers every chunk written before it;
* every connection carries its message definition and type hash (from the Jazzy typestore for
  standard types) and its offered QoS profiles, in the MCAP channel (``offered_qos_profiles``
  and ``topic_type_hash``, as rosbag2 Jazzy writes them) and in ``metadata.yaml``, whose
  ``ros_distro`` is ``jazzy``;
* an existing output is refused unless ``overwrite=True``, and even then only a directory that
  looks like a bag is removed;
* message records are appended to the pending chunk, and chunks closed, here rather than by
  rosbags' per-record ``McapWriter.write`` (a third of its time per message), with the same
  bytes and bookkeeping; ``test/test_bag_fastwrite.py`` compares the files of both paths.

No rclpy here; message builders for the offline tools are in :mod:`bags.messages`.
"""
from __future__ import annotations

import shutil
import struct
import time
import zlib
from collections import defaultdict
from dataclasses import dataclass
from io import BytesIO
from itertools import chain
from pathlib import Path
from typing import Any, Sequence

from msg_defs.errors import BagError

__all__ = ['BagWriter', 'Handle', 'prepare_output', 'make_qos', 'DEFAULT_CHUNK_SECONDS']

DEFAULT_CHUNK_SECONDS = 0.5
_BAG_FILES = ('.mcap', '.db3', '.yaml', '.zstd')

# MCAP records written by the fast path (layouts fixed by the MCAP spec, all little-endian).
# Message: opcode 0x05, record length u64, channel id u16, sequence u32, log time u64, publish
# time u64, then the data; rosbags writes sequence 0 and publish time = log time.
_MSG_HEAD = struct.Struct('<BQHIQQ')
_MSG_FIXED = _MSG_HEAD.size - 9          # record length without the data
# Chunk: opcode, length, start u64, end u64, uncompressed size u64, crc u32, compression (u32
# length + bytes), then records length u64 + records.
_CHUNK_HEAD = struct.Struct('<BQQQQII')
# Message index: opcode 0x07, length, channel id u16, entries length u32, then (log time u64,
# offset u64) pairs.
_INDEX_HEAD = struct.Struct('<BQHI')
# Chunk index (kept in memory by rosbags until the summary is written): start, end, chunk
# offset, chunk length, message index offsets length, then (channel id u16, offset u64) pairs,
# message index length, compression, compressed size, uncompressed size.
_CINDEX_HEAD = struct.Struct('<QQQQI')
_CINDEX_ENTRY = struct.Struct('<HQ')
_U64 = struct.Struct('<Q')
_U32 = struct.Struct('<I')
_CHUNK_LIMIT = 2**20                     # rosbags closes a chunk once it exceeds 1 MiB
_NO_START = 2**63 - 1                    # rosbags' "no message yet" start time
#: Data types the fast path takes as they are (len() is their size in bytes); anything else
#: (a memoryview of wider items, say) goes through rosbags.
_RAW_TYPES = (bytes, bytearray)


def _jazzy(metadata_yaml: str) -> str:
    """The bag metadata with ``ros_distro: jazzy``, as rosbag2 Jazzy writes it (rosbags
    writes ``rosbags``)."""
    from msg_defs.typedesc import ROS_DISTRO

    return metadata_yaml.replace('ros_distro: rosbags', f'ros_distro: {ROS_DISTRO}')


def prepare_output(path: str | Path, *, overwrite: bool) -> Path:
    """Make sure ``path`` can be created as a new bag directory.

    Raises :class:`BagError` when it exists and ``overwrite`` is False, or when it exists but
    does not look like a bag (a directory holding anything but bag files), so that
    ``--overwrite`` can never delete unrelated data.
    """
    path = Path(path)
    if not path.exists():
        return path
    if not overwrite:
        msg = f'{path} already exists; refusing to overwrite it (pass --overwrite to replace it)'
        raise BagError(msg)
    if path.is_dir():
        others = [p.name for p in path.iterdir()
                  if p.is_dir() or not p.name.endswith(_BAG_FILES)]
        if others:
            msg = (f'{path} exists and holds files that are not part of a bag '
                   f'({", ".join(sorted(others)[:5])}); not removing it even with --overwrite')
            raise BagError(msg)
        shutil.rmtree(path)
    else:
        msg = f'{path} exists and is a file, not a bag directory; not removing it'
        raise BagError(msg)
    return path


def make_qos(*, reliable: bool = True, transient_local: bool = False, depth: int = 100,
             keep_all: bool = False) -> Any:
    """A rosbags ``Qos`` tuple (infinite deadline, lifespan and lease, automatic liveliness)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    inf = QosTime(2147483647, 4294967295)
    return Qos(history=QosHistory.KEEP_ALL if keep_all else QosHistory.KEEP_LAST,
               depth=int(depth),
               reliability=QosReliability.RELIABLE if reliable else QosReliability.BEST_EFFORT,
               durability=(QosDurability.TRANSIENT_LOCAL if transient_local
                           else QosDurability.VOLATILE),
               deadline=inf, lifespan=inf, liveliness=QosLiveliness.AUTOMATIC,
               liveliness_lease_duration=inf, avoid_ros_namespace_conventions=False)


@dataclass(frozen=True)
class Handle:
    """A topic registered with :meth:`BagWriter.add_topic`."""

    topic: str
    msgtype: str
    connection: Any


class BagWriter:
    """rosbag2 bag writer with time-bounded chunks. Use as a context manager or call close().

    Parameters
    ----------
    path : str or Path
        The bag directory to create (``<path>/<name>.mcap`` and ``metadata.yaml``).
    overwrite : bool
        Replace an existing bag directory (see :func:`prepare_output`).
    chunk_seconds : float, s
        Close the pending chunk and flush once its oldest message is this old (wall clock).
        0 disables time-based chunks (rosbags then closes chunks at 1 MiB only).
    compress : bool
        zstd-compress chunks (MCAP storage compression; readers decompress transparently).
    fast_path : bool
        Append message records and close chunks here, with the same bytes and bookkeeping as
        rosbags but without its per-record overhead. Used only when the rosbags writer exposes
        the state it needs (checked once); False always goes through rosbags (the tests
        compare both).
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False,
                 chunk_seconds: float = DEFAULT_CHUNK_SECONDS, compress: bool = False,
                 typestore: Any = None, fast_path: bool = True) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
        from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

        self.path = prepare_output(path, overwrite=overwrite)
        self.chunk_seconds = float(chunk_seconds)
        if typestore is None:
            from bags.reader import jazzy_typestore
            typestore = jazzy_typestore(fresh=False)
        self._own_typestore = False
        self.typestore = typestore
        self._w = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            self._w.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        try:
            self._w.open()
        except WriterError as exc:
            msg = f'{self.path}: cannot create the bag: {exc}'
            raise BagError(msg) from exc
        storage = self._w.storage
        if not (hasattr(storage, 'close_chunk') and hasattr(storage, 'chunk')
                and hasattr(storage, 'bio')):
            self._w.abort()
            msg = ('this rosbags version has no MCAP close_chunk(); time-bounded chunks (crash '
                   'safety) are unavailable; install rosbags 0.10-0.11')
            raise BagError(msg)
        # Every chunk gets its CRC (rosbags writes 0 = "none"), so readers and --salvage can
        # tell a damaged chunk from a sound one. The wrapper catches rosbags' own 1 MiB chunk
        # closes too, because McapWriter.write calls self.close_chunk().
        self._orig_close_chunk = storage.close_chunk
        storage.close_chunk = self._close_chunk_with_crc  # type: ignore[method-assign]
        # rosbag2 (Jazzy) puts the type hash in each MCAP channel's metadata, next to the
        # offered QoS profiles; rosbags writes only the latter.
        storage.add_connection = self._add_channel  # type: ignore[method-assign]
        #: The rosbags storage the fast path appends to, or None to always use rosbags.
        self._fast: Any = storage if fast_path and self._fast_path_supported() else None
        self._chunk_open_since: float | None = None
        self.handles: dict[str, Handle] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def _fast_path_supported(self) -> bool:
        """Whether this rosbags version keeps the writer state the fast path maintains.

        The record layouts are fixed by the MCAP spec; what could differ between rosbags
        versions is where the writer keeps its bookkeeping, so every attribute used by
        :meth:`_append`, :meth:`write_records` and :meth:`_close_chunk_fast` is checked here,
        once.
        """
        try:
            from rosbags.rosbag2 import storage_mcap as sm
            from rosbags.rosbag2.enums import CompressionMode
        except ImportError:  # pragma: no cover - other rosbags
            return False
        w = self._w
        st = w.storage
        ch = getattr(st, 'chunk', None)
        return (isinstance(st, getattr(sm, 'McapWriter', ()))
                and isinstance(ch, getattr(sm, 'PendingChunk', ()))
                and isinstance(getattr(ch, 'bio', None), BytesIO)
                and isinstance(getattr(ch, 'msgs', None), defaultdict)
                and all(isinstance(getattr(o, a, None), int) for o, a in (
                    (ch, 'message_start_time'), (ch, 'message_end_time'),
                    (st, 'message_start_time'), (st, 'message_end_time'),
                    (w, 'min_timestamp'), (w, 'max_timestamp')))
                and isinstance(getattr(st, 'channel_stats', None), dict)
                and isinstance(getattr(st, 'chunks', None), list)
                and isinstance(getattr(st, 'compression', None), str)
                and callable(getattr(st, 'compressor', None))
                and isinstance(getattr(w, 'counts', None), dict)
                # per-message compression rewrites the data; leave that to rosbags
                and getattr(w, 'compression_mode', None) != CompressionMode.MESSAGE)

    def _add_channel(self, connection: Any, offered_qos_profiles: str) -> None:
        """The MCAP channel record as rosbag2 Jazzy writes it: ``offered_qos_profiles`` and
        ``topic_type_hash`` (RIHS01) in its metadata."""
        from rosbags.rosbag2.storage_mcap import Channel, write_channel, write_string

        st = self._w.storage
        meta = BytesIO()
        for key, value in (('offered_qos_profiles', offered_qos_profiles),
                           ('topic_type_hash', str(connection.digest or ''))):
            write_string(meta, key)
            write_string(meta, value)
        st.channels.append(Channel(connection.id, connection.msgtype, connection.topic,
                                   connection.ext.serialization_format, meta.getvalue()))
        st.channel_stats[connection.id] = 0
        write_channel(st.chunk.bio, st.channels[-1], st.schemas)

    def _close_chunk_with_crc(self) -> None:
        if self._fast is not None and self._w.storage is self._fast:
            self._close_chunk_fast()
            return
        st = self._w.storage
        crc = zlib.crc32(st.chunk.bio.getbuffer())
        start = st.bio.tell()
        self._orig_close_chunk()
        end = st.bio.tell()
        # chunk record: opcode u8, length u64, start u64, end u64, uncompressed size u64, crc
        st.bio.seek(start + 1 + 8 + 24)
        st.bio.write(struct.pack('<I', crc))
        st.bio.seek(end)

    def _close_chunk_fast(self) -> None:
        """rosbags' ``close_chunk`` followed by the CRC patch, in a few bulk writes.

        Writes the same bytes (the CRC goes in directly instead of being patched over a 0) and
        leaves the same state: the chunk index entry in ``storage.chunks`` and a new empty
        pending chunk. The message index entries are packed in one call per channel instead
        of two ``write_uint64`` per message.
        """
        st = self._w.storage
        ch = st.chunk
        usize = ch.bio.tell()
        raw = ch.bio.getvalue()
        crc = zlib.crc32(raw)
        compressed = st.compressor(raw)
        comp = st.compression.encode()
        t0, t1 = ch.message_start_time, ch.message_end_time
        bio = st.bio
        chunk_start = bio.tell()
        bio.write(_CHUNK_HEAD.pack(0x06, 8 * 3 + 4 + 4 + len(comp) + 8 + len(compressed),
                                   t0, t1, usize, crc, len(comp)))
        bio.write(comp + _U64.pack(len(compressed)))
        bio.write(compressed)
        chunk_end = bio.tell()
        offsets: list[tuple[int, int]] = []
        parts: list[bytes] = []
        pos = chunk_end
        for cid, msgs in ch.msgs.items():
            n = 16 * len(msgs)
            offsets.append((cid, pos))
            parts.append(_INDEX_HEAD.pack(0x07, 2 + 4 + n, cid, n))
            parts.append(struct.pack(f'<{2 * len(msgs)}Q', *chain.from_iterable(msgs)))
            pos += 9 + 2 + 4 + n
        bio.write(b''.join(parts))
        index_end = bio.tell()
        rec = BytesIO()     # rosbags' close() writes it using its tell(), so fill it by writes
        rec.write(_CINDEX_HEAD.pack(t0, t1, chunk_start, chunk_end - chunk_start,
                                    len(offsets) * _CINDEX_ENTRY.size))
        rec.write(b''.join([_CINDEX_ENTRY.pack(c, o) for c, o in offsets]))
        rec.write(_U64.pack(index_end - chunk_end) + _U32.pack(len(comp)) + comp
                  + _U64.pack(len(compressed)) + _U64.pack(usize))
        st.chunks.append(rec)
        st.chunk = type(ch)(_NO_START, 0, BytesIO(), defaultdict(list))

    def _top_level_copy(self, n_schemas: int) -> None:
        """Also write the new schema/channel records outside any chunk (valid MCAP: identical
        duplicates), so a salvage can decode later chunks even if the chunk holding the
        originals is lost."""
        try:
            from rosbags.rosbag2 import storage_mcap as sm

            st = self._w.storage
            for schema in st.schemas[n_schemas:]:
                sm.write_schema(st.bio, schema)
            sm.write_channel(st.bio, st.channels[-1], st.schemas)
        except (ImportError, AttributeError, TypeError):  # pragma: no cover - other rosbags
            pass

    # -- topics -------------------------------------------------------------------------------
    def add_topic(self, topic: str, msgtype: str, *, qos: Sequence[Any] = (),
                  msgdef: str | None = None, digest: str | None = None) -> Handle:
        """Register a topic; ``msgdef``/``digest`` default to the typestore's definition."""
        if topic in self.handles:
            h = self.handles[topic]
            if h.msgtype != msgtype:
                msg = f'{self.path}: topic {topic!r} already added with type {h.msgtype!r}'
                raise BagError(msg)
            return h
        kw: dict[str, Any] = {}
        if msgdef and digest:
            kw = {'msgdef': msgdef, 'rihs01': digest}
        elif msgtype in self.typestore.fielddefs:
            kw = {'typestore': self.typestore}
        elif msgdef:
            from rosbags.typesys import get_types_from_msg

            if not self._own_typestore:      # never register into a shared store
                from bags.reader import jazzy_typestore
                fresh = jazzy_typestore()
                fresh.register({k: v for k, v in self.typestore.fielddefs.items()
                                if k not in fresh.fielddefs})
                self.typestore, self._own_typestore = fresh, True
            try:
                self.typestore.register(get_types_from_msg(msgdef, msgtype))
            except Exception as exc:  # noqa: BLE001 - rosbags raises several types here
                msg = f'{self.path}: cannot parse the message definition of {msgtype}: {exc}'
                raise BagError(msg) from exc
            kw = {'msgdef': msgdef, 'rihs01': self.typestore.hash_rihs01(msgtype)}
        else:
            msg = (f'{self.path}: no message definition known for {msgtype!r} (topic '
                   f'{topic!r}); it is not a ROS 2 Jazzy standard type')
            raise BagError(msg)
        st = self._w.storage
        n_schemas = len(st.schemas)
        conn = self._w.add_connection(topic, msgtype, offered_qos_profiles=list(qos), **kw)
        self._top_level_copy(n_schemas)
        h = Handle(topic, msgtype, conn)
        self.handles[topic] = h
        self.counts[topic] = 0
        return h

    # -- data ---------------------------------------------------------------------------------
    def write(self, handle: Handle, log_ns: int, data: bytes | memoryview) -> None:
        """Append one serialized (CDR) message with log time ``log_ns`` (ns)."""
        t = int(log_ns)
        st = self._fast
        if (st is None or self._w.storage is not st or type(data) not in _RAW_TYPES
                or self.handles.get(handle.topic) is not handle):
            # closed writer, foreign handle, unusual data: rosbags' checks and errors apply
            self._w.write(handle.connection, t, data)
        else:
            self._append(st, handle.connection, t, data)
        self.counts[handle.topic] += 1
        if self._chunk_open_since is None:
            self._chunk_open_since = time.monotonic()

    def _append(self, st: Any, conn: Any, t: int, data: bytes | bytearray) -> None:
        """What rosbags' ``Writer.write`` + ``McapWriter.write`` do, with one struct pack."""
        cid = conn.id
        try:
            head = _MSG_HEAD.pack(5, _MSG_FIXED + len(data), cid, 0, t, t)
        except struct.error:
            # a time outside u64: let rosbags raise its own error, as without the fast path
            self._w.write(conn, t, data)
            return
        if t < st.message_start_time:
            st.message_start_time = t
        if t > st.message_end_time:
            st.message_end_time = t
        st.channel_stats[cid] += 1
        ch = st.chunk
        if t < ch.message_start_time:
            ch.message_start_time = t
        if t > ch.message_end_time:
            ch.message_end_time = t
        bio = ch.bio
        ch.msgs[cid].append((t, bio.tell()))
        bio.write(head)
        bio.write(data)
        if bio.tell() > _CHUNK_LIMIT:
            st.close_chunk()
        w = self._w
        w.counts[cid] += 1
        if t < w.min_timestamp:
            w.min_timestamp = t
        if t > w.max_timestamp:
            w.max_timestamp = t

    def write_many(self, handle: Handle | Sequence[Handle], log_ns: Sequence[int],
                   datas: Sequence[bytes]) -> None:
        """Append several messages in order; the same as calling :meth:`write` for each.

        Parameters
        ----------
        handle : Handle or sequence of Handle
            One topic for all messages, or one handle per message (interleaved topics).
        log_ns : sequence of int, ns
            Log time of each message.
        datas : sequence of bytes
            Serialized (CDR) messages.
        """
        n = len(datas)
        hs: Sequence[Handle] = [handle] * n if isinstance(handle, Handle) else handle
        if len(hs) != n or len(log_ns) != n:
            msg = (f'write_many: {len(hs)} handles, {len(log_ns)} times and {n} messages; '
                   f'expected equal numbers')
            raise ValueError(msg)
        st = self._fast
        if st is None or self._w.storage is not st:
            for h, t, d in zip(hs, log_ns, datas):
                self.write(h, t, d)
            return
        i = 0
        while i < n:
            i, usual = self._append_run(hs, log_ns, datas, i)
            if not usual:
                self.write(hs[i], log_ns[i], datas[i])   # rosbags' checks and errors apply
                i += 1

    def write_records(self, block: Any, sizes: Any, handles: Sequence[Handle], hidx: Any,
                      logs: Any) -> bool:
        """Append complete MCAP Message records, already laid out back to back in ``block``
        (uint8 array; record i is ``sizes[i]`` bytes, on topic ``handles[hidx[i]]`` with log
        time ``logs[i]``, its channel id, sequence 0 and publish time = log time already in
        place). The same bytes and bookkeeping as :meth:`write` of each, chunks closed at the
        same records. Returns False, writing nothing, when the fast path is not in use.
        """
        import numpy as np

        st = self._fast
        if st is None or self._w.storage is not st:
            return False
        n = int(np.size(sizes))
        if n == 0:
            return True
        if self._chunk_open_since is None:
            self._chunk_open_since = time.monotonic()
        sizes = np.asarray(sizes, dtype=np.int64)
        hidx = np.asarray(hidx, dtype=np.intp)
        logs = np.asarray(logs, dtype=np.int64)
        cid_of = np.array([h.connection.id for h in handles], dtype=np.int64)
        ends = np.cumsum(sizes)
        starts = ends - sizes
        raw = memoryview(np.ascontiguousarray(block, dtype=np.uint8)).cast('B')
        w = self._w
        i = 0
        while i < n:
            ch = st.chunk
            pos0 = ch.bio.tell()
            over = np.flatnonzero(pos0 + ends[i:] - starts[i] > _CHUNK_LIMIT)
            j = i + int(over[0]) + 1 if over.size else n
            ch.bio.write(raw[int(starts[i]):int(ends[j - 1])])
            offs = pos0 + starts[i:j] - starts[i]
            lg = logs[i:j]
            cids = cid_of[hidx[i:j]]
            # channels in order of first appearance: the message index records follow it
            _, first = np.unique(cids, return_index=True)
            for cid in cids[np.sort(first)].tolist():
                sel = cids == cid
                count = int(np.count_nonzero(sel))
                ch.msgs[cid].extend(zip(lg[sel].tolist(), offs[sel].tolist()))
                st.channel_stats[cid] += count
                w.counts[cid] += count
            lo, hi = int(lg.min()), int(lg.max())
            st.message_start_time = min(st.message_start_time, lo)
            st.message_end_time = max(st.message_end_time, hi)
            ch.message_start_time = min(ch.message_start_time, lo)
            ch.message_end_time = max(ch.message_end_time, hi)
            w.min_timestamp = min(w.min_timestamp, lo)
            w.max_timestamp = max(w.max_timestamp, hi)
            if over.size:
                st.close_chunk()
            i = j
        for h, c in zip(handles, np.bincount(hidx, minlength=len(handles)).tolist()):
            if c:
                self.counts[h.topic] += c
        return True

    def _append_run(self, hs: Sequence[Handle], log_ns: Sequence[int], datas: Sequence[bytes],
                    i: int) -> tuple[int, bool]:
        """Append records ``i:j`` of a :meth:`write_many` batch through :meth:`write_records`.

        Stops at the end of the batch or before a record the fast path does not take (returns
        ``(j, False)``; the caller hands it to :meth:`write`, so rosbags' checks and errors
        apply): data that is not bytes, a handle of another writer, a time outside u64.
        """
        known = self.handles
        slot: dict[int, int] = {}
        run_h: list[Handle] = []
        pack = _MSG_HEAD.pack
        fixed, raw_types = _MSG_FIXED, _RAW_TYPES
        parts: list[bytes] = []
        sizes: list[int] = []
        hidx: list[int] = []
        logs: list[int] = []
        j, usual = i, True
        for h, t, d in zip(hs[i:], log_ns[i:], datas[i:]):
            try:
                t = int(t)
                if type(d) not in raw_types or known.get(h.topic) is not h:
                    usual = False
                    break
                head = pack(5, fixed + len(d), h.connection.id, 0, t, t)
            except (TypeError, ValueError, AttributeError, struct.error):
                usual = False
                break
            k = slot.get(id(h))
            if k is None:
                k = slot[id(h)] = len(run_h)
                run_h.append(h)
            parts.append(head)
            parts.append(d)
            sizes.append(len(head) + len(d))
            hidx.append(k)
            logs.append(t)
            j += 1
        if j > i:
            import numpy as np

            self.write_records(np.frombuffer(b''.join(parts), np.uint8), sizes, run_h, hidx,
                               logs)
        return j, usual

    def maybe_flush(self, now: float | None = None) -> bool:
        """Close the pending chunk if it is ``chunk_seconds`` old; True when it did."""
        if self._chunk_open_since is None or self.chunk_seconds <= 0:
            return False
        now = time.monotonic() if now is None else now
        if now - self._chunk_open_since < self.chunk_seconds:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Close the pending chunk (if it holds messages) and push the file to the OS."""
        st = self._w.storage
        if st is None:
            return
        if st.chunk.msgs:
            st.close_chunk()
        st.bio.flush()
        self._chunk_open_since = None

    def close(self) -> None:
        """Finalise: last chunk, summary section, footer and ``metadata.yaml``."""
        if self.closed:
            return
        self.closed = True
        storage = self._w.storage
        orig = storage.close

        def close(version: int, metadata: str) -> None:
            orig(version, _jazzy(metadata))

        storage.close = close      # the copy of metadata.yaml inside the MCAP file
        self._w.close()
        meta = self.path / 'metadata.yaml'
        if meta.exists():
            meta.write_text(_jazzy(meta.read_text('utf8')), 'utf8')

    def abort(self) -> None:
        """Stop without finalising (the chunks already flushed stay salvageable)."""
        if not self.closed:
            self.closed = True
            self._w.abort()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, et: Any, ev: Any, tb: Any) -> None:
        if et is None:
            self.close()
        else:
            self.abort()

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())
