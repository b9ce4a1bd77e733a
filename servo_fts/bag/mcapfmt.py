"""Low-level MCAP record scanning (spec: mcap.dev/spec), used by the fast reader and by reindex.

Only reading is done here; every MCAP file this package writes comes from `mcap.writer.Writer`.
A record is `opcode u8 | length u64 | body`; strings are `u32 length | utf-8`; maps are
`u32 byte length | key/value pairs`.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field

MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_STATISTICS, OP_METADATA = 0x07, 0x08, 0x0B, 0x0C
OP_METADATA_INDEX, OP_DATA_END = 0x0D, 0x0F
FOOTER_LEN = 1 + 8 + 20  # opcode, length, body

_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_REC = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK = struct.Struct("<QQQI")


class McapFormatError(Exception):
    pass


def read_str(buf: memoryview | bytes, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos : pos + n]).decode("utf-8", "replace"), pos + n


def read_bytes(buf: memoryview | bytes, pos: int, size: struct.Struct = _U32) -> tuple[bytes, int]:
    (n,) = size.unpack_from(buf, pos)
    pos += size.size
    return bytes(buf[pos : pos + n]), pos + n


def read_str_map(buf: memoryview | bytes, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    out: dict[str, str] = {}
    while pos < end:
        k, pos = read_str(buf, pos)
        v, pos = read_str(buf, pos)
        out[k] = v
    return out, end


@dataclass
class Schema:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass
class Channel:
    id: int
    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str] = field(default_factory=dict)


def parse_schema(body: memoryview) -> Schema:
    (sid,) = _U16.unpack_from(body, 0)
    name, pos = read_str(body, 2)
    enc, pos = read_str(body, pos)
    data, _ = read_bytes(body, pos)
    return Schema(sid, name, enc, data)


def parse_channel(body: memoryview) -> Channel:
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = read_str(body, 4)
    enc, pos = read_str(body, pos)
    meta, _ = read_str_map(body, pos)
    return Channel(cid, sid, topic, enc, meta)


def parse_metadata(body: memoryview) -> tuple[str, dict[str, str]]:
    name, pos = read_str(body, 0)
    meta, _ = read_str_map(body, pos)
    return name, meta


def parse_statistics(body: memoryview) -> dict[str, object]:
    count, _nschema, _nchan, _natt, _nmeta, nchunk, t0, t1 = struct.unpack_from("<QHIIIIQQ", body, 0)
    pos = struct.calcsize("<QHIIIIQQ")
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    end = pos + n
    counts: dict[int, int] = {}
    while pos < end:
        cid, c = struct.unpack_from("<HQ", body, pos)
        counts[cid] = c
        pos += 10
    return {"message_count": count, "chunk_count": nchunk, "start": t0, "end": t1, "channel_counts": counts}


def has_footer(buf: memoryview | bytes) -> bool:
    """True when the file ends with a footer record and the closing magic (i.e. it was finished)."""
    n = len(buf)
    if n < len(MAGIC) * 2 + FOOTER_LEN:
        return False
    return bytes(buf[n - 8 :]) == MAGIC and buf[n - 8 - FOOTER_LEN] == OP_FOOTER


def footer(buf: memoryview | bytes) -> tuple[int, int]:
    """(summary_start, summary_offset_start) of a finished file."""
    pos = len(buf) - 8 - FOOTER_LEN + 9
    return struct.unpack_from("<QQ", buf, pos)


def iter_records(buf: memoryview | bytes, pos: int = 8, end: int | None = None) -> Iterator[tuple[int, int, int]]:
    """(opcode, body_start, body_end) of each complete top-level record from `pos`.

    Stops quietly at the first record that does not fit (a truncated file)."""
    end = len(buf) if end is None else end
    rec = _REC.unpack_from
    while pos + 9 <= end:
        op, n = rec(buf, pos)
        body = pos + 9
        if body + n > end:
            return
        yield op, body, body + n
        pos = body + n


def chunk_records(buf: memoryview, body_start: int, body_end: int) -> tuple[memoryview, int, int, str]:
    """Where the records of a chunk are: (buffer, start, end, compression).

    For an uncompressed chunk the buffer is `buf` itself (no copy)."""
    _t0, _t1, usize, _crc = _CHUNK.unpack_from(buf, body_start)
    comp, pos = read_str(buf, body_start + _CHUNK.size)
    (n,) = _U64.unpack_from(buf, pos)
    pos += 8
    if pos + n > body_end:
        raise McapFormatError("chunk records run past the chunk")
    if not comp:
        return buf, pos, pos + n, comp
    data = bytes(buf[pos : pos + n])
    try:
        return _decompress(comp, data, usize)
    except ImportError as exc:
        raise McapFormatError(f"chunk compression {comp!r} needs the Python package {exc.name!r}") from None


def _decompress(comp: str, data: bytes, usize: int) -> tuple[memoryview, int, int, str]:
    if comp == "zstd":
        import zstandard

        out = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
    elif comp == "lz4":
        import lz4.frame

        out = lz4.frame.decompress(data)
    else:
        raise McapFormatError(f"unsupported chunk compression {comp!r}")
    return memoryview(out), 0, len(out), comp


def chunk_crc_ok(buf: memoryview, body_start: int, body_end: int) -> bool:
    import zlib

    _, _, _, crc = _CHUNK.unpack_from(buf, body_start)
    if crc == 0:
        return True
    rbuf, s, e, _ = chunk_records(buf, body_start, body_end)
    return zlib.crc32(rbuf[s:e]) == crc


MSG_HEADER = _MSG
