"""A forgiving, record-by-record scanner of MCAP files, for diagnosis and ``--salvage``.

The normal read path (:mod:`bags.reader`) uses rosbags, which relies on the summary section at
the end of the file. A recording cut short by SIGKILL, a full disk or a partial copy has no
summary, and its last chunk may be incomplete. This scanner walks the data section from the
start instead: every complete record is taken, every chunk that decompresses to its declared
size (and matches its CRC, when the writer stored one) is unpacked, and the walk stops at the
first record that runs past the end of the file. Nothing here imports ROS.

MCAP records are ``opcode (u8) | length (u64 LE) | content``; see https://mcap.dev/spec.
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, TypeVar

__all__ = ['MAGIC', 'ScanSchema', 'ScanChannel', 'ScanMessage', 'ScanResult', 'scan_mcap',
           'ChunkRef', 'Unsupported', 'chunk_plan', 'chunk_messages', 'chunk_records']

MAGIC = b'\x89MCAP0\r\n'
T = TypeVar('T')

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_DATA_END = 0x0F

_U16 = struct.Struct('<H')
_U32 = struct.Struct('<I')
_U64 = struct.Struct('<Q')
_REC = struct.Struct('<BQ')
_MSG = struct.Struct('<HIQQ')
_CHUNK = struct.Struct('<QQQI')


@dataclass(frozen=True)
class ScanSchema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ScanChannel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class ScanMessage:
    channel_id: int
    log_time: int       #: ns
    publish_time: int   #: ns
    data: bytes


@dataclass
class ScanResult:
    """Everything recoverable from one MCAP file.

    ``complete`` is True when the scan reached the data-end record or the footer, i.e. the file
    was finalised. ``problems`` lists, in order, every defect found (empty for a sound file).
    """

    path: Path
    size: int
    profile: str = ''
    schemas: dict[int, ScanSchema] = field(default_factory=dict)
    channels: dict[int, ScanChannel] = field(default_factory=dict)
    messages: list[ScanMessage] = field(default_factory=list)
    chunks_ok: int = 0
    chunks_bad: int = 0
    complete: bool = False
    truncated_at: int | None = None   #: byte offset of the first incomplete record
    orphans: int = 0                  #: messages whose channel record was not recovered
    problems: list[str] = field(default_factory=list)

    @property
    def bytes_unread(self) -> int:
        return 0 if self.truncated_at is None else self.size - self.truncated_at


class _Bad(Exception):
    pass


def _str(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise _Bad('string runs past its record')
    return bytes(buf[pos:pos + n]).decode(), pos + n


def _bytes(buf: bytes | memoryview, pos: int, width: struct.Struct) -> tuple[bytes, int]:
    (n,) = width.unpack_from(buf, pos)
    pos += width.size
    if pos + n > len(buf):
        raise _Bad('byte array runs past its record')
    return bytes(buf[pos:pos + n]), pos + n


def _schema(c: memoryview) -> ScanSchema:
    (sid,) = _U16.unpack_from(c, 0)
    name, pos = _str(c, 2)
    enc, pos = _str(c, pos)
    data, _ = _bytes(c, pos, _U32)
    return ScanSchema(sid, name, enc, data)


def _channel(c: memoryview) -> ScanChannel:
    cid, sid = struct.unpack_from('<HH', c, 0)
    topic, pos = _str(c, 4)
    enc, pos = _str(c, pos)
    (mlen,) = _U32.unpack_from(c, pos)
    pos += 4
    end = pos + mlen
    if end > len(c):
        raise _Bad('channel metadata runs past its record')
    meta: dict[str, str] = {}
    while pos < end:
        k, pos = _str(c, pos)
        v, pos = _str(c, pos)
        meta[k] = v
    return ScanChannel(cid, sid, topic, enc, meta)


def _decompress(data: bytes, compression: str, size: int) -> bytes:
    if compression == '':
        return data
    if compression == 'zstd':
        try:
            from compression import zstd  # type: ignore[import-not-found]  # Python >= 3.14
        except ImportError:
            from backports import zstd  # type: ignore[no-redef]
        return bytes(zstd.decompress(data))
    if compression == 'lz4':
        import lz4.frame  # type: ignore[import-untyped]
        return bytes(lz4.frame.decompress(data))
    raise _Bad(f'unknown chunk compression {compression!r}')


def _records(buf: memoryview, on_record: object) -> None:
    """Walk the records of a decompressed chunk (all must be complete)."""
    pos = 0
    n = len(buf)
    while pos < n:
        if pos + _REC.size > n:
            raise _Bad('record header runs past the chunk')
        op, length = _REC.unpack_from(buf, pos)
        pos += _REC.size
        if pos + length > n:
            raise _Bad(f'record 0x{op:02x} runs past the chunk')
        on_record(op, buf[pos:pos + length])  # type: ignore[operator]
        pos += length


def scan_mcap(path: str | Path) -> ScanResult:
    """Scan ``path`` and return everything that can be recovered from it.

    Never raises for damaged content; defects are listed in :attr:`ScanResult.problems`.
    Raises ``OSError`` when the file cannot be read at all.
    """
    path = Path(path)
    raw = path.read_bytes()
    res = ScanResult(path=path, size=len(raw))
    buf = memoryview(raw)
    if raw[:8] != MAGIC:
        res.problems.append('the file does not start with the MCAP magic bytes')
        res.truncated_at = 0
        return res

    def take(op: int, c: memoryview, into: list[ScanMessage]) -> None:
        try:
            if op == OP_SCHEMA:
                s = _schema(c)
                res.schemas[s.id] = s
            elif op == OP_CHANNEL:
                ch = _channel(c)
                res.channels[ch.id] = ch
            elif op == OP_MESSAGE:
                cid, _seq, log_t, pub_t = _MSG.unpack_from(c, 0)
                into.append(ScanMessage(cid, log_t, pub_t, bytes(c[_MSG.size:])))
        except struct.error as exc:
            raise _Bad(f'record 0x{op:02x} is malformed: {exc}') from exc

    pos = 8
    n = len(raw)
    chunk_no = 0
    while True:
        if pos == n:
            res.truncated_at = pos
            res.problems.append(f'the file ends at byte {pos} without a data-end record or '
                                f'footer (recording was not finalised)')
            break
        if pos + _REC.size > n:
            res.truncated_at = pos
            res.problems.append(f'incomplete record header at byte {pos} (file truncated)')
            break
        op, length = _REC.unpack_from(buf, pos)
        start = pos + _REC.size
        if start + length > n:
            res.truncated_at = pos
            what = f'chunk {chunk_no + 1}' if op == OP_CHUNK else f'record 0x{op:02x}'
            res.problems.append(f'{what} at byte {pos} needs {length} bytes but only '
                                f'{n - start} remain (file truncated)')
            break
        content = buf[start:start + length]
        pos = start + length
        if op in (OP_FOOTER, OP_DATA_END):
            res.complete = True
            break
        if op == OP_HEADER:
            try:
                res.profile, _ = _str(content, 0)
            except (_Bad, struct.error):
                res.problems.append('malformed header record')
            continue
        if op == OP_CHUNK:
            chunk_no += 1
            msgs: list[ScanMessage] = []
            try:
                _start_t, _end_t, usize, crc = _CHUNK.unpack_from(content, 0)
                comp, p = _str(content, _CHUNK.size)
                data, _ = _bytes(content, p, _U64)
                plain = _decompress(data, comp, usize)
                if len(plain) != usize:
                    raise _Bad(f'decompresses to {len(plain)} bytes, header says {usize}')
                if crc and zlib.crc32(plain) != crc:
                    raise _Bad('CRC mismatch')
                _records(memoryview(plain), lambda o, c: take(o, c, msgs))
            except (_Bad, struct.error, UnicodeDecodeError, RuntimeError, ValueError,
                    OSError) as exc:
                res.chunks_bad += 1
                res.problems.append(f'chunk {chunk_no} at byte {pos - length - _REC.size} '
                                    f'is damaged ({exc}); its messages are lost')
                continue
            res.chunks_ok += 1
            res.messages.extend(msgs)
            continue
        try:
            take(op, content, res.messages)
        except _Bad as exc:
            res.problems.append(f'{exc} at byte {start - _REC.size}')
    known = [m for m in res.messages if m.channel_id in res.channels]
    res.orphans = len(res.messages) - len(known)
    if res.orphans:
        res.problems.append(f'{res.orphans} messages refer to channels whose definition was lost')
    res.messages = known
    return res


# -- fast reading of a sound, time-ordered file ------------------------------------------------
class Unsupported(Exception):
    """The file is not one :func:`chunk_plan` can read as rosbags would; use rosbags."""


@dataclass(frozen=True)
class ChunkRef:
    offset: int          #: byte offset of the chunk record
    start: int           #: message start time, ns
    end: int             #: message end time, ns
    usize: int
    crc: int
    compression: str
    data_at: int         #: byte offset of the compressed records
    size: int            #: compressed size


def chunk_plan(path: str | Path) -> tuple[list[ChunkRef], dict[int, ScanChannel],
                                          dict[int, ScanSchema]]:
    """The chunks of a finalised MCAP file, and its top-level channels and schemas, read from
    the record headers only (the chunks' contents are not read).

    Raises :class:`Unsupported` unless reading the chunks one after the other, each sorted by
    log time (stably), gives the order in which rosbags yields the messages (it merges the
    chunks by time, ties by file offset): every message must be in a chunk, and every chunk
    must start no earlier than all earlier chunks end.
    """
    chunks: list[ChunkRef] = []
    channels: dict[int, ScanChannel] = {}
    schemas: dict[int, ScanSchema] = {}
    latest = -1
    in_summary = False
    with open(path, 'rb') as f:
        if f.read(8) != MAGIC:
            raise Unsupported('no MCAP magic')
        pos = 8
        while True:
            head = f.read(_REC.size)
            if len(head) < _REC.size:
                raise Unsupported('no footer')
            op, length = _REC.unpack(head)
            start = pos + _REC.size
            if op == OP_FOOTER:
                break
            if op == OP_DATA_END:
                in_summary = True     # the summary repeats schemas and channels: keep reading
            if op == OP_MESSAGE:
                raise Unsupported('messages outside chunks')
            if op == OP_CHUNK and not in_summary:
                fixed = f.read(_CHUNK.size + 4)
                t0, t1, usize, crc = _CHUNK.unpack_from(fixed, 0)
                (n,) = _U32.unpack_from(fixed, _CHUNK.size)
                comp = f.read(n).decode()
                (size,) = _U64.unpack(f.read(8))
                data_at = start + _CHUNK.size + 4 + n + 8
                if data_at + size > start + length or t0 < latest:
                    raise Unsupported('chunk layout or order')
                latest = max(latest, t1)
                chunks.append(ChunkRef(pos, t0, t1, usize, crc, comp, data_at, size))
            elif op in (OP_SCHEMA, OP_CHANNEL):
                content = f.read(length)
                try:
                    if op == OP_SCHEMA:
                        s = _schema(memoryview(content))
                        schemas[s.id] = s
                    else:
                        ch = _channel(memoryview(content))
                        channels[ch.id] = ch
                except (_Bad, struct.error, UnicodeDecodeError) as exc:
                    raise Unsupported(str(exc)) from exc
            pos = start + length
            f.seek(pos)
    return chunks, channels, schemas


def _chunk_plain(f: object, c: ChunkRef) -> bytes:
    """The decompressed, checked records of chunk ``c`` (raises :class:`_Bad`)."""
    f.seek(c.data_at)  # type: ignore[attr-defined]
    plain = _decompress(f.read(c.size), c.compression, c.usize)  # type: ignore[attr-defined]
    if len(plain) != c.usize:
        raise _Bad(f'chunk at byte {c.offset} decompresses to {len(plain)} bytes, '
                   f'header says {c.usize}')
    if c.crc and zlib.crc32(plain) != c.crc:
        raise _Bad(f'chunk at byte {c.offset} fails its CRC')
    return plain


def chunk_messages(f: object, c: ChunkRef, wanted: dict[int, tuple[str, str]],
                   make: Callable[[str, str, int, bytes], T]) -> list[T]:
    """``make(topic, type, log time, data)`` for each message of chunk ``c`` on a ``wanted``
    channel (channel id -> (topic, type)), stably sorted by log time. Raises :class:`_Bad`
    for a chunk that does not decompress or check.

    It walks the records itself rather than through :func:`chunk_records`: building that
    function's four lists for every record and then a second loop made reading a recorded
    graph ~30 % slower (measured on a 600 s, 5-topic bag)."""
    plain = _chunk_plain(f, c)
    out: list[T] = []
    add = out.append
    rec, msg = _REC.unpack_from, _MSG.unpack_from
    hs, ms = _REC.size, _MSG.size
    get = wanted.get
    pos, n = 0, len(plain)
    ordered, last = True, -1
    while pos < n:
        op, length = rec(plain, pos)
        body = pos + hs
        end = body + length
        if end > n:
            raise _Bad(f'chunk at byte {c.offset}: record 0x{op:02x} runs past the chunk')
        if op == OP_MESSAGE:
            cid, _seq, log_t, _pub = msg(plain, body)
            tt = get(cid)
            if tt is not None:
                add(make(tt[0], tt[1], log_t, plain[body + ms:end]))
                if log_t < last:
                    ordered = False
                last = log_t
        pos = end
    if not ordered:
        out.sort(key=lambda m: m[2])   # type: ignore[index]  # stable, as rosbags sorts
    return out


def chunk_records(f: object, c: ChunkRef
                  ) -> tuple[bytes, list[int], list[int], list[int], list[int]]:
    """The decompressed bytes of chunk ``c`` and, for each of its message records in file
    order: the record's byte offset, its size (header included), channel id and log time."""
    plain = _chunk_plain(f, c)
    at: list[int] = []
    sizes: list[int] = []
    cids: list[int] = []
    logs: list[int] = []
    rec, msg = _REC.unpack_from, _MSG.unpack_from
    hs = _REC.size
    pos, n = 0, len(plain)
    while pos < n:
        op, length = rec(plain, pos)
        end = pos + hs + length
        if end > n:
            raise _Bad(f'chunk at byte {c.offset}: record 0x{op:02x} runs past the chunk')
        if op == OP_MESSAGE:
            cid, _seq, log_t, _pub = msg(plain, pos + hs)
            at.append(pos)
            sizes.append(end - pos)
            cids.append(cid)
            logs.append(log_t)
        pos = end
    return plain, at, sizes, cids, logs
