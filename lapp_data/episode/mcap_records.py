"""A minimal MCAP record parser: exactly what reading an episode needs (https://mcap.dev/spec).

Episodes are parsed record by record with ``struct`` rather than through ``mcap.reader``:
that library decodes every field through a Python-level stream read, which made it most of
build_shards' time per episode. The whole file is in memory anyway (one read serves the
CRCs, the hash and the parse). Only schema, channel, message, chunk (uncompressed, zstd or
lz4) and metadata records are parsed, and the summary's metadata index for
``is_complete_episode``; every other record is skipped by its length, as the spec asks of
readers. Nothing here knows what an episode's channels mean (``lapp_data.episode.reader``).
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import lz4.frame
import zstandard

from lapp_data.episode.types import EpisodeError

MCAP_MAGIC = b"\x89MCAP0\r\n"
_RECORD = struct.Struct("<BQ")  # opcode, record length
_FOOTER = struct.Struct("<BQQQI")  # opcode, record length, summary_start, summary_offset_start, summary_crc
_DATA_END = struct.Struct("<BQI")  # opcode, record length, data_section_crc
_MESSAGE = struct.Struct("<HIQQ")  # channel_id, sequence, log_time, publish_time; the data follows
_CHANNEL = struct.Struct("<HH")  # channel id, schema id; topic, message encoding, metadata follow
_SCHEMA = struct.Struct("<H")  # schema id; name, encoding, data follow
_CHUNK = struct.Struct("<QQQI")  # message start/end time, uncompressed size, uncompressed CRC
_U32, _U64 = struct.Struct("<I"), struct.Struct("<Q")
_METADATA_INDEX_NAME_AT = 16  # after the metadata record's offset and length (two uint64)
_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_METADATA, _OP_METADATA_INDEX, _OP_DATA_END = 0x0C, 0x0D, 0x0F
_TAIL = _FOOTER.size + len(MCAP_MAGIC)
_SUMMARY_CRC_EXCLUDES = 4 + len(MCAP_MAGIC)  # the CRC covers the footer up to its own CRC field


class CorruptRecord(ValueError):
    """A record that does not parse; the callers name the file."""


def _string(body: memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(body, pos)
    end = pos + _U32.size + n
    if end > len(body):
        raise CorruptRecord("a string runs past the end of its record")
    return str(body[pos + _U32.size:end], "utf-8"), end


def _string_map(body: memoryview, pos: int) -> dict[str, str]:
    (n,) = _U32.unpack_from(body, pos)
    pos += _U32.size
    end = pos + n
    entries = {}
    while pos < end:
        key, pos = _string(body, pos)
        entries[key], pos = _string(body, pos)
    if pos != end:
        raise CorruptRecord("a map's entries do not fill its length")
    return entries


def _records(view: memoryview) -> Iterable[tuple[int, memoryview]]:
    """(opcode, body) of each record in ``view``, a section of an MCAP file or a chunk's records."""
    pos, end = 0, len(view)
    while pos < end:
        opcode, length = _RECORD.unpack_from(view, pos)
        start = pos + _RECORD.size
        pos = start + length
        if pos > end:
            raise CorruptRecord(f"record (opcode 0x{opcode:02x}) runs past the end of its section")
        yield opcode, view[start:pos]


def _chunk_records(body: memoryview) -> memoryview:
    """The decompressed, CRC-checked records of a chunk record."""
    _, _, size, crc = _CHUNK.unpack_from(body)
    compression, pos = _string(body, _CHUNK.size)
    (n,) = _U64.unpack_from(body, pos)
    compressed = body[pos + _U64.size:pos + _U64.size + n]
    if len(compressed) != n:
        raise CorruptRecord("chunk records run past the end of the chunk")
    if compression == "zstd":
        records = zstandard.ZstdDecompressor().decompress(compressed, max_output_size=size)
    elif compression == "lz4":
        records = lz4.frame.decompress(compressed)
    elif compression == "":
        records = bytes(compressed)
    else:
        raise CorruptRecord(f"chunk compression {compression!r} is not supported (zstd, lz4 or none)")
    if len(records) != size:
        raise CorruptRecord(f"chunk decompresses to {len(records)} bytes, its header says {size}")
    if crc and zlib.crc32(records) != crc:
        raise CorruptRecord("chunk CRC mismatch")
    return memoryview(records)


@dataclass
class DataSection:
    """What an episode needs from an MCAP data section, messages in file order."""

    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    schemas: dict[int, tuple[str, str]] = field(default_factory=dict)
    """id -> (name, encoding)"""
    channels: dict[int, tuple[str, str, int]] = field(default_factory=dict)
    """id -> (topic, message encoding, schema id)"""
    messages: list[tuple[int, int, int, bytes]] = field(default_factory=list)
    """(channel id, sequence, log time, data)"""

    def read(self, view: memoryview, in_chunk: bool = False) -> None:
        for opcode, body in _records(view):
            if opcode == _OP_MESSAGE:
                channel_id, sequence, log_time, _ = _MESSAGE.unpack_from(body)
                self.messages.append((channel_id, sequence, log_time, bytes(body[_MESSAGE.size:])))
            elif opcode == _OP_CHANNEL:
                channel_id, schema_id = _CHANNEL.unpack_from(body)
                topic, pos = _string(body, _CHANNEL.size)
                encoding, _ = _string(body, pos)
                self._define(self.channels, "channel", channel_id, (topic, encoding, schema_id))
            elif opcode == _OP_SCHEMA:
                (schema_id,) = _SCHEMA.unpack_from(body)
                name, pos = _string(body, _SCHEMA.size)
                encoding, _ = _string(body, pos)
                self._define(self.schemas, "schema", schema_id, (name, encoding))
            elif opcode == _OP_CHUNK and not in_chunk:
                self.read(_chunk_records(body), in_chunk=True)
            elif opcode == _OP_METADATA and not in_chunk:
                name, pos = _string(body, 0)
                self.metadata.append((name, _string_map(body, pos)))

    @staticmethod
    def _define(table: dict, kind: str, key: int, value: tuple) -> None:
        # writers repeat a schema or channel record in every chunk that uses it; that is fine, a change is not
        if table.setdefault(key, value) != value:
            raise CorruptRecord(f"{kind} id {key} is defined twice, differently: {table[key]} and {value}")


def _footer(tail: bytes | memoryview, path: Path) -> tuple[int, int]:
    """(summary_start, summary_crc) from a file's last ``_TAIL`` bytes."""
    if len(tail) < _TAIL:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (too short)")
    opcode, length, summary_start, _, summary_crc = _FOOTER.unpack_from(tail, len(tail) - _TAIL)
    if opcode != _OP_FOOTER or length != _FOOTER.size - _RECORD.size:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad footer)")
    if tail[-len(MCAP_MAGIC):] != MCAP_MAGIC:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad trailing magic)")
    if summary_start == 0:
        raise EpisodeError(f"{path}: MCAP summary missing (unfinished write?)")
    return summary_start, summary_crc


def _summary(rest: memoryview, summary_crc: int, path: Path) -> memoryview:
    """The summary section's records; ``rest`` is the file from ``summary_start`` to its end."""
    if summary_crc and zlib.crc32(rest[:len(rest) - _SUMMARY_CRC_EXCLUDES]) != summary_crc:
        raise EpisodeError(f"{path}: MCAP summary CRC mismatch: corrupt file")
    return rest[:len(rest) - _TAIL]


def data_section(data: bytes, path: Path) -> memoryview:
    """The data section's records, once magic, footer, summary and both CRCs check out.

    The mcap format puts CRCs on chunks only by default; the writer also records the
    data-section and summary CRCs, which cover the metadata records, so a flipped bit in the
    scene JSON cannot pass as a different, valid scene.
    """
    view = memoryview(data)
    if not data.startswith(MCAP_MAGIC):
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad magic)")
    footer_at = len(data) - _TAIL
    summary_start, summary_crc = _footer(view[max(footer_at, 0):], path)
    if not len(MCAP_MAGIC) + _DATA_END.size <= summary_start <= footer_at:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (bad footer)")
    _summary(view[summary_start:], summary_crc, path)
    data_end_at = summary_start - _DATA_END.size  # the Data End record closes the data section
    opcode, length, data_crc = _DATA_END.unpack_from(data, data_end_at)
    if opcode != _OP_DATA_END or length != _DATA_END.size - _RECORD.size:
        raise EpisodeError(f"{path}: not a readable MCAP file: truncated or corrupt (no Data End record)")
    if data_crc and zlib.crc32(view[:data_end_at]) != data_crc:
        raise EpisodeError(f"{path}: MCAP data section CRC mismatch: corrupt file")
    return view[len(MCAP_MAGIC):data_end_at]


def indexed_metadata_names(stream: IO[bytes], path: Path) -> set[str] | None:
    """The names in the summary's metadata index, reading only the file's ends; None when the
    file does not start like an MCAP file or its footer points outside it.

    Raises EpisodeError, CorruptRecord, struct.error or UnicodeDecodeError for a corrupt end.
    """
    size = stream.seek(0, os.SEEK_END)
    stream.seek(0)
    if stream.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
        return None
    stream.seek(max(size - _TAIL, 0))
    summary_start, summary_crc = _footer(stream.read(), path)
    if not len(MCAP_MAGIC) <= summary_start <= size - _TAIL:
        return None
    stream.seek(summary_start)
    summary = _summary(memoryview(stream.read()), summary_crc, path)
    return {_string(body, _METADATA_INDEX_NAME_AT)[0]
            for opcode, body in _records(summary) if opcode == _OP_METADATA_INDEX}


__all__ = ["CorruptRecord", "DataSection", "MCAP_MAGIC", "data_section", "indexed_metadata_names"]
