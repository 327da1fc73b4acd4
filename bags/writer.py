"""Writing rosbag2 bags: MCAP storage, ``metadata.yaml`` version 9, time-bounded chunks.

A thin layer over ``rosbags.rosbag2.Writer`` that adds what a crash-tolerant recorder needs:

* the pending chunk is closed and the file flushed to the OS every ``chunk_seconds`` (0.5 s by
  default), so a SIGKILL loses at most that much data plus what was still queued, and
  :func:`bags.mcapscan.scan_mcap` recovers every chunk written before it;
* every connection carries its message definition and type hash (from the Jazzy typestore for
  standard types) and its offered QoS profiles, in the MCAP channel and in ``metadata.yaml``;
* an existing output is refused unless ``overwrite=True``, and even then only a directory that
  looks like a bag is removed.

No rclpy here; message builders for the offline tools are in :mod:`bags.messages`.
"""
from __future__ import annotations

import shutil
import struct
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

from msg_defs.errors import BagError

__all__ = ['BagWriter', 'Handle', 'prepare_output', 'make_qos', 'DEFAULT_CHUNK_SECONDS']

DEFAULT_CHUNK_SECONDS = 0.5
_BAG_FILES = ('.mcap', '.db3', '.yaml', '.zstd')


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
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False,
                 chunk_seconds: float = DEFAULT_CHUNK_SECONDS, compress: bool = False,
                 typestore: Any = None) -> None:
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
        self._chunk_open_since: float | None = None
        self.handles: dict[str, Handle] = {}
        self.counts: dict[str, int] = {}
        self.closed = False

    def _close_chunk_with_crc(self) -> None:
        st = self._w.storage
        crc = zlib.crc32(st.chunk.bio.getbuffer())
        start = st.bio.tell()
        self._orig_close_chunk()
        end = st.bio.tell()
        # chunk record: opcode u8, length u64, start u64, end u64, uncompressed size u64, crc
        st.bio.seek(start + 1 + 8 + 24)
        st.bio.write(struct.pack('<I', crc))
        st.bio.seek(end)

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
        self._w.write(handle.connection, int(log_ns), data)
        self.counts[handle.topic] += 1
        if self._chunk_open_since is None:
            self._chunk_open_since = time.monotonic()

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
        self._w.close()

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
