"""Reading what a cut-short MCAP bag holds: a recording that never closed.

A robot whose power fails, or a ``ros2 bag record`` killed hard, leaves an MCAP file without
its summary and footer (and a directory without ``metadata.yaml``); readers that start from
the footer (rosbags' included) refuse the whole file. MCAP is a sequence of records
(``opcode: u8, length: u64 LE, content``; https://mcap.dev/spec), so everything written
before the cut can be read front to back: schemas, channels, messages at the top level or in
chunks (compressed with zstd or lz4, as rosbag2 writes them). The record the cut went
through (usually the last, partly written chunk) is dropped.

`SalvagedMcap` offers the part of rosbags' ``AnyReader`` that `BagRobot` uses
(``connections``, ``messages``, ``deserialize``, ``start_time``/``end_time``, ``close``).
"""

from __future__ import annotations

import logging
import mmap
import struct
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

log = logging.getLogger(__name__)

MAGIC = b"\x89MCAP0\r\n"
_SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _DATA_END, _FOOTER = 0x03, 0x04, 0x05, 0x06, 0x0F, 0x02


@dataclass
class SalvagedConnection:
    """A channel of the salvaged file, with the fields of a rosbags ``Connection`` that
    readers of bags use."""

    id: int
    topic: str
    msgtype: str
    msgcount: int = 0


class _Cut(Exception):
    """The file ends inside a record."""


def _take(buf: Any, at: int, n: int) -> tuple[bytes, int]:
    if at + n > len(buf):
        raise _Cut
    return buf[at : at + n], at + n


def _u16(buf: bytes, at: int) -> tuple[int, int]:
    b, at = _take(buf, at, 2)
    return struct.unpack("<H", b)[0], at


def _u32(buf: bytes, at: int) -> tuple[int, int]:
    b, at = _take(buf, at, 4)
    return struct.unpack("<I", b)[0], at


def _u64(buf: bytes, at: int) -> tuple[int, int]:
    b, at = _take(buf, at, 8)
    return struct.unpack("<Q", b)[0], at


def _string(buf: bytes, at: int) -> tuple[str, int]:
    n, at = _u32(buf, at)
    b, at = _take(buf, at, n)
    return b.decode("utf-8", errors="replace"), at


def _decompress(data: bytes, compression: str) -> bytes:
    if compression == "":
        return data
    if compression == "zstd":
        try:
            from compression import zstd  # type: ignore[import-not-found]  # Python >= 3.14
        except ImportError:
            from backports import zstd
        return bytes(zstd.decompress(data))
    if compression == "lz4":
        from lz4.frame import decompress as lz4_decompress  # type: ignore[import-untyped]

        return bytes(lz4_decompress(data))
    raise ValueError(f"unknown MCAP chunk compression {compression!r}")


def _records(buf: bytes) -> Iterator[tuple[int, bytes]]:
    """``(opcode, content)`` of every whole record of ``buf``; stops at a cut."""
    at = 0
    while at < len(buf):
        try:
            op_b, at2 = _take(buf, at, 1)
            n, at2 = _u64(buf, at2)
            content, at2 = _take(buf, at2, n)
        except _Cut:
            return
        at = at2
        yield op_b[0], content


def is_mcap(path: Path) -> bool:
    try:
        with path.open("rb") as fh:
            return fh.read(8) == MAGIC
    except OSError:
        return False


class SalvagedMcap:
    """The whole records of an MCAP file read front to back (see the module docstring).

    :param path: the ``.mcap`` file.
    :param typestore: a rosbags typestore to decode CDR with (message types the file's
        ``ros2msg`` schemas define are added to it when it lacks them).
    :raises ValueError: not an MCAP file, or no whole message in it.
    """

    def __init__(self, path: Path, typestore: Any) -> None:
        self.path = Path(path)
        self.typestore = typestore
        self._fh: BinaryIO | None = None
        self.cut_short = True  # no footer seen
        self.bytes_lost = 0
        self._schemas: dict[int, tuple[str, str, bytes]] = {}
        self._channels: dict[int, SalvagedConnection] = {}
        self._chunks: list[int] = []  # file offsets of whole chunk records
        self.start_time = 0
        self.end_time = 0
        self._index()

    # --- pass 1: what is there ------------------------------------------------------------
    def _index(self) -> None:
        with self.path.open("rb") as fh, mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as mm:
            self._index_buffer(mm)
        self._register_types()

    def _index_buffer(self, data: Any) -> None:
        """Pass 1 over the file's bytes (an mmap: a large bag is not read into memory)."""
        if len(data) < len(MAGIC) or data[: len(MAGIC)] != MAGIC:
            raise ValueError(f"{self.path}: not an MCAP file")
        at = len(MAGIC)
        stamps: list[int] = []  # log times (ns) of the messages of known channels
        while at < len(data):
            start = at
            try:
                op_b, at = _take(data, at, 1)
                n, at = _u64(data, at)
                content, at = _take(data, at, n)
            except _Cut:
                self.bytes_lost = len(data) - start
                break
            op = op_b[0]
            if op == _FOOTER:
                self.cut_short = False
                break
            records = [(op, content)]
            if op == _CHUNK:
                try:
                    records = self._chunk_records(content)
                except (_Cut, ValueError, OSError) as exc:  # a corrupt chunk: skip it
                    log.warning("%s: a chunk at byte %d is unreadable (%s)", self.path, start, exc)
                    continue
                self._chunks.append(start)
            stamps.extend(t for rop, rc in records if (t := self._meta(rop, rc)) is not None)
        if not stamps:
            raise ValueError(f"{self.path}: no whole message before the file ends")
        self.start_time, self.end_time = min(stamps), max(stamps) + 1

    def _chunk_records(self, content: bytes) -> list[tuple[int, bytes]]:
        at = 8 + 8  # message start / end time
        _size, at = _u64(content, at)
        _crc, at = _u32(content, at)
        compression, at = _string(content, at)
        n, at = _u64(content, at)
        body, at = _take(content, at, n)
        return list(_records(_decompress(body, compression)))

    def _meta(self, op: int, c: bytes) -> int | None:
        """Take a schema or channel in; count a message: its log time (ns), else None."""
        if op == _SCHEMA:
            sid, at = _u16(c, 0)
            name, at = _string(c, at)
            encoding, at = _string(c, at)
            n, at = _u32(c, at)
            self._schemas[sid] = (name, encoding, c[at : at + n])
        elif op == _CHANNEL:
            cid, at = _u16(c, 0)
            sid, at = _u16(c, at)
            topic, at = _string(c, at)
            schema = self._schemas.get(sid)
            if cid not in self._channels:  # the summary repeats the data section's channels
                self._channels[cid] = SalvagedConnection(cid, topic, schema[0] if schema else "")
        elif op == _MESSAGE:
            cid, at = _u16(c, 0)
            _seq, at = _u32(c, at)
            t, at = _u64(c, at)
            conn = self._channels.get(cid)
            if conn is not None:
                conn.msgcount += 1
                return t
        return None

    def _register_types(self) -> None:
        from rosbags.typesys import get_types_from_msg

        known = self.typestore.types
        for name, encoding, text in self._schemas.values():
            if name in known or encoding != "ros2msg":
                continue
            try:
                # rosbag2 schemas: the type's definition, then its dependencies after lines
                # of '=' with "MSG: pkg/Type"
                parts = text.decode("utf-8").split("\n" + "=" * 80 + "\n")
                types = dict(get_types_from_msg(parts[0], name))
                for part in parts[1:]:
                    head, _, body = part.partition("\n")
                    dep = head.removeprefix("MSG: ").strip()
                    if "/" in dep and "/msg/" not in dep:
                        dep = dep.replace("/", "/msg/", 1)
                    if dep and dep not in known:
                        types.update(get_types_from_msg(body, dep))
                self.typestore.register(types)
            except Exception as exc:  # an undecodable custom type: its topic stays unusable
                log.warning("%s: cannot read the definition of %s (%s)", self.path, name, exc)

    # --- the reader interface BagRobot uses ---------------------------------------------
    @property
    def connections(self) -> list[SalvagedConnection]:
        return [c for c in self._channels.values() if c.msgcount > 0 and c.msgtype]

    def messages(
        self, connections: Sequence[SalvagedConnection] = ()
    ) -> Iterator[tuple[SalvagedConnection, int, bytes]]:
        """``(connection, log time ns, raw CDR)`` of the messages on ``connections`` (all
        when empty), chunk by chunk in file order, each chunk's in log-time order."""
        want = {c.id for c in connections} if connections else set(self._channels)
        with self.path.open("rb") as fh:
            fh.seek(len(MAGIC))
            batch: list[tuple[int, int, bytes]] = []
            for op, content in self._file_records(fh):
                if op == _CHUNK:
                    yield from self._flush(batch)
                    batch = []
                    chunk = [
                        m
                        for iop, ic in self._chunk_records(content)
                        if iop == _MESSAGE and (m := self._message(ic, want)) is not None
                    ]
                    chunk.sort(key=lambda m: m[1])
                    yield from self._flush(chunk)
                elif op == _MESSAGE:
                    m = self._message(content, want)
                    if m is not None:
                        batch.append(m)
                elif op in (_DATA_END, _FOOTER):
                    break
            yield from self._flush(sorted(batch, key=lambda m: m[1]))

    def _file_records(self, fh: BinaryIO) -> Iterator[tuple[int, bytes]]:
        chunks = set(self._chunks)
        while True:
            start = fh.tell()
            head = fh.read(9)
            if len(head) < 9:
                return
            op, n = head[0], struct.unpack("<Q", head[1:])[0]
            content = fh.read(n)
            if len(content) < n:
                return
            if op == _CHUNK and start not in chunks:
                continue  # the unreadable chunk pass 1 skipped
            yield op, content

    def _message(self, c: bytes, want: set[int]) -> tuple[int, int, bytes] | None:
        cid = struct.unpack("<H", c[:2])[0]
        if cid not in want or cid not in self._channels:
            return None
        t = struct.unpack("<Q", c[6:14])[0]
        return cid, t, c[22:]

    def _flush(
        self, batch: list[tuple[int, int, bytes]]
    ) -> Iterator[tuple[SalvagedConnection, int, bytes]]:
        for cid, t, raw in batch:
            yield self._channels[cid], t, raw

    def deserialize(self, raw: bytes, msgtype: str) -> Any:
        return self.typestore.deserialize_cdr(raw, msgtype)

    def open(self) -> None:
        return None

    def close(self) -> None:
        return None
