"""BagReader: fast offline reading of rosbag2 MCAP bags, without DDS.

The MCAP file is memory-mapped and scanned once: for the topics asked for, the reader keeps
(log time, publish time, offset, size) of each message in numpy arrays and does not copy the
payloads. Our message types are then decoded straight from the mapped bytes with numpy:
a CDR message of a fixed layout (Float64, Bool, a JointState or Float64MultiArray whose names
and sizes do not change) is a fixed-stride record, so a column is one gather. Anything else is
deserialised with rclpy.serialization (no DDS involved).
"""

from __future__ import annotations

import json
import mmap
import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from servo_fts.bag import mcapfmt as fmt
from servo_fts.bag.errors import BagError
from servo_fts.bag.writer import EVENTS_RECORD, EXPERIMENT_RECORD, METADATA_FILE


@dataclass
class TopicEntry:
    name: str
    type: str
    count: int = 0
    channel_ids: list[int] = field(default_factory=list)
    offered_qos_profiles: Any = None
    type_description_hash: str = ""


@dataclass
class RawSeries:
    """Where one topic's messages are in the file: numpy arrays, one entry per message."""

    topic: str
    type: str
    log_ns: np.ndarray
    pub_ns: np.ndarray
    offsets: np.ndarray
    sizes: np.ndarray
    buf: np.ndarray  # uint8 view of the data the offsets point into

    def __len__(self) -> int:
        return len(self.offsets)

    def payload(self, i: int) -> bytes:
        o = int(self.offsets[i])
        return self.buf[o : o + int(self.sizes[i])].tobytes()


def find_bag_files(path: str | Path) -> tuple[Path, Path, Path | None]:
    """(bag directory, .mcap file, metadata.yaml or None) for a bag directory or an .mcap file."""
    p = Path(path)
    if not p.exists():
        raise BagError(f"no bag at {p}: no such file or directory")
    if p.is_file():
        if p.suffix != ".mcap":
            raise BagError(f"{p} is not a bag: give a rosbag2 bag directory or an .mcap file")
        meta = p.parent / METADATA_FILE
        return p.parent, p, meta if meta.is_file() else None
    meta = p / METADATA_FILE
    mcaps = sorted(p.glob("*.mcap"))
    if meta.is_file():
        try:
            doc = yaml.safe_load(meta.read_text())
            info = doc["rosbag2_bagfile_information"]
            storage = info.get("storage_identifier", "")
            files = [Path(f) for f in info.get("relative_file_paths", [])]
        except (OSError, yaml.YAMLError, TypeError, KeyError) as exc:
            raise BagError(f"{meta}: not a rosbag2 metadata file ({exc.__class__.__name__})") from None
        if storage != "mcap":
            raise BagError(f"{p}: storage {storage!r} is not supported; servo_fts reads MCAP bags")
        if len(files) != 1:
            raise BagError(f"{p}: bags split into {len(files)} files are not supported (one .mcap expected)")
        mcap_path = p / files[0].name
        if not mcap_path.is_file():
            raise BagError(f"{p}: metadata.yaml names {files[0]} but the file is missing")
        return p, mcap_path, meta
    if mcaps:
        raise BagError(
            f"{p} has no metadata.yaml (was the recording killed?); run `reindex {p}` to make it readable"
        )
    raise BagError(f"{p} is not a rosbag2 bag: no metadata.yaml and no .mcap file")


class BagReader:
    """Open a bag (directory or .mcap file) for reading; use as a context manager or call close()."""

    def __init__(self, path: str | Path):
        self.dir, self.mcap_path, self.metadata_path = find_bag_files(path)
        self.path = Path(path)
        try:
            self._file = open(self.mcap_path, "rb")
        except OSError as exc:
            raise BagError(f"cannot open {self.mcap_path}: {exc.strerror}") from None
        size = self.mcap_path.stat().st_size
        if size < 8:
            self._file.close()
            raise BagError(f"{self.mcap_path} is empty or truncated: not an MCAP file")
        self._mm = mmap.mmap(self._file.fileno(), 0, access=mmap.ACCESS_READ)
        self._view = memoryview(self._mm)
        if bytes(self._view[:8]) != fmt.MAGIC:
            self.close()
            raise BagError(f"{self.mcap_path} is not an MCAP file (bad magic)")
        if not fmt.has_footer(self._view):
            self.close()
            raise BagError(
                f"{self.mcap_path} is truncated (no MCAP footer: the recorder was probably killed); "
                f"run `reindex {self.dir}` to recover its complete chunks"
            )
        self.metadata: dict[str, Any] = {}
        if self.metadata_path is not None:
            try:
                self.metadata = yaml.safe_load(self.metadata_path.read_text())["rosbag2_bagfile_information"]
            except (OSError, yaml.YAMLError, TypeError, KeyError):
                self.close()
                raise BagError(f"{self.metadata_path}: not a rosbag2 metadata file") from None
        self.schemas: dict[int, fmt.Schema] = {}
        self.channels: dict[int, fmt.Channel] = {}
        self.statistics: dict[str, Any] | None = None
        self.profile = ""
        self.library = ""
        self._metadata_offsets: list[tuple[str, int, int]] = []
        try:
            self._read_summary()
        except (struct.error, fmt.McapFormatError, UnicodeDecodeError) as exc:
            self.close()
            raise BagError(f"{self.mcap_path}: corrupt MCAP summary ({exc})") from None

    # -- opening ----------------------------------------------------------------------------
    def _read_summary(self) -> None:
        v = self._view
        op, b0, b1 = next(fmt.iter_records(v, 8))
        if op == fmt.OP_HEADER:
            self.profile, pos = fmt.read_str(v, b0)
            self.library, _ = fmt.read_str(v, pos)
        summary_start, _ = fmt.footer(v)
        if summary_start == 0:  # no summary: everything comes from one linear pass
            self._linear_index()
            return
        end = len(v) - 8 - fmt.FOOTER_LEN
        for op, b0, b1 in fmt.iter_records(v, summary_start, end):
            body = v[b0:b1]
            if op == fmt.OP_SCHEMA:
                s = fmt.parse_schema(body)
                self.schemas[s.id] = s
            elif op == fmt.OP_CHANNEL:
                c = fmt.parse_channel(body)
                self.channels[c.id] = c
            elif op == fmt.OP_STATISTICS:
                self.statistics = fmt.parse_statistics(body)
            elif op == fmt.OP_METADATA_INDEX:
                off, length = struct.unpack_from("<QQ", body, 0)
                name, _ = fmt.read_str(body, 16)
                self._metadata_offsets.append((name, off, length))

    def _linear_index(self) -> None:
        counts: dict[int, int] = {}
        for op, b0, b1, buf in self._walk():
            if op == fmt.OP_SCHEMA:
                s = fmt.parse_schema(buf[b0:b1])
                self.schemas[s.id] = s
            elif op == fmt.OP_CHANNEL:
                c = fmt.parse_channel(buf[b0:b1])
                self.channels[c.id] = c
            elif op == fmt.OP_MESSAGE:
                (cid,) = struct.unpack_from("<H", buf, b0)
                counts[cid] = counts.get(cid, 0) + 1
            elif op == fmt.OP_METADATA:
                self._metadata_offsets.append((fmt.parse_metadata(buf[b0:b1])[0], b0 - 9, b1 - b0 + 9))
        self.statistics = {"message_count": sum(counts.values()), "channel_counts": counts}

    def _walk(self) -> Iterator[tuple[int, int, int, Any]]:
        """Every data-section record, with chunks opened: (opcode, body start, body end, buffer)."""
        v = self._view
        for op, b0, b1 in fmt.iter_records(v, 8):
            if op == fmt.OP_CHUNK:
                buf, s, e, _ = fmt.chunk_records(v, b0, b1)
                for op2, c0, c1 in fmt.iter_records(buf, s, e):
                    yield op2, c0, c1, buf
            elif op == fmt.OP_DATA_END:
                return
            else:
                yield op, b0, b1, v

    def close(self) -> None:
        try:
            self._view.release()
            self._mm.close()
        except (AttributeError, BufferError, ValueError):
            pass
        self._file.close()

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- what is in it ---------------------------------------------------------------------
    @property
    def topics(self) -> dict[str, TopicEntry]:
        counts = (self.statistics or {}).get("channel_counts", {})
        out: dict[str, TopicEntry] = {}
        for cid, ch in sorted(self.channels.items()):
            schema = self.schemas.get(ch.schema_id)
            entry = out.setdefault(ch.topic, TopicEntry(ch.topic, schema.name if schema else ""))
            entry.channel_ids.append(cid)
            entry.count += int(counts.get(cid, 0))
            entry.type_description_hash = ch.metadata.get("topic_type_hash", "")
            qos = ch.metadata.get("offered_qos_profiles", "")
            entry.offered_qos_profiles = yaml.safe_load(qos) if qos else []
        return out

    @property
    def message_count(self) -> int:
        return int((self.statistics or {}).get("message_count", 0))

    def mcap_metadata(self) -> dict[str, dict[str, str]]:
        out: dict[str, dict[str, str]] = {}
        for name, off, _ in self._metadata_offsets:
            op, b0, b1 = next(fmt.iter_records(self._view, off))
            if op == fmt.OP_METADATA:
                out[name] = fmt.parse_metadata(self._view[b0:b1])[1]
        return out

    @property
    def experiment(self) -> dict[str, Any] | None:
        """The experiment configuration the recorder stored, or None for a foreign bag."""
        return self._json_record(EXPERIMENT_RECORD)

    @property
    def events(self) -> dict[str, Any] | None:
        """When the experiment runner actually applied its set points and faults (None if not stored)."""
        return self._json_record(EVENTS_RECORD)

    def _json_record(self, name: str) -> dict[str, Any] | None:
        rec = self.mcap_metadata().get(name)
        text = rec.get("json") if rec else (self.metadata.get("custom_data") or {}).get(name)
        if not text:
            return None
        try:
            return json.loads(text)
        except ValueError:
            raise BagError(f"{self.path}: the stored experiment configuration is not valid JSON") from None

    # -- messages --------------------------------------------------------------------------
    def _channels_for(self, topics: list[str] | None) -> dict[int, str]:
        known = self.topics
        if topics is None:
            return {cid: t for t, e in known.items() for cid in e.channel_ids}
        out = {}
        for t in topics:
            full = t if t.startswith("/") else "/" + t
            if full not in known:
                raise BagError(f"{self.path}: no topic {full} in the bag (it has {', '.join(known) or 'none'})")
            out.update({cid: full for cid in known[full].channel_ids})
        return out

    def scan(self, topics: list[str] | None = None) -> dict[str, RawSeries]:
        """One pass over the file: per topic, where its messages are (no payload copies)."""
        try:
            return self._scan(topics)
        except (struct.error, fmt.McapFormatError) as exc:
            raise BagError(f"{self.mcap_path}: cannot read its messages: {exc}") from None

    def _scan(self, topics: list[str] | None) -> dict[str, RawSeries]:
        want = self._channels_for(topics)
        cols: dict[str, tuple[list[int], list[int], list[int], list[int]]] = {
            t: ([], [], [], []) for t in want.values()
        }
        extra: list[bytes] = []
        base_extra = len(self._view)
        hdr = fmt.MSG_HEADER.unpack_from
        rec = struct.Struct("<BQ").unpack_from
        u16 = struct.Struct("<H").unpack_from
        v = self._view
        for op, b0, b1 in fmt.iter_records(v, 8):
            if op == fmt.OP_CHUNK:
                buf, s, e, comp = fmt.chunk_records(v, b0, b1)
                shift = 0
                if comp:  # decompressed records live in their own buffer; keep it and shift offsets
                    shift = base_extra + sum(len(x) for x in extra)
                    extra.append(bytes(buf))
                pos = s
                while pos < e:
                    op2, n = rec(buf, pos)
                    body = pos + 9
                    if op2 == fmt.OP_MESSAGE:
                        cid = u16(buf, body)[0]
                        t = want.get(cid)
                        if t is not None:
                            _, _, log_t, pub_t = hdr(buf, body)
                            c = cols[t]
                            c[0].append(log_t)
                            c[1].append(pub_t)
                            c[2].append(body + 22 + shift)
                            c[3].append(n - 22)
                    pos = body + n
            elif op == fmt.OP_MESSAGE:
                cid = u16(v, b0)[0]
                t = want.get(cid)
                if t is not None:
                    _, _, log_t, pub_t = hdr(v, b0)
                    c = cols[t]
                    c[0].append(log_t)
                    c[1].append(pub_t)
                    c[2].append(b0 + 22)
                    c[3].append(b1 - b0 - 22)
            elif op == fmt.OP_DATA_END:
                break
        buf_arr = np.frombuffer(self._mm, dtype=np.uint8)
        if extra:
            buf_arr = np.concatenate([buf_arr, *(np.frombuffer(x, dtype=np.uint8) for x in extra)])
        types = {t: e.type for t, e in self.topics.items()}
        out = {}
        for t, (lt, pt, off, sz) in cols.items():
            log_ns = np.asarray(lt, dtype=np.int64)
            order = np.argsort(log_ns, kind="stable")
            out[t] = RawSeries(t, types[t], log_ns[order], np.asarray(pt, dtype=np.int64)[order],
                               np.asarray(off, dtype=np.int64)[order], np.asarray(sz, dtype=np.int64)[order], buf_arr)
        return out

    def messages(self, topics: list[str] | None = None) -> Iterator[tuple[str, int, int, bytes]]:
        """(topic, log time ns, publish time ns, CDR bytes) in file order (what replay sends)."""
        want = self._channels_for(topics)
        for op, b0, b1, buf in self._walk():
            if op == fmt.OP_MESSAGE:
                cid, _, log_t, pub_t = fmt.MSG_HEADER.unpack_from(buf, b0)
                t = want.get(cid)
                if t is not None:
                    yield t, log_t, pub_t, bytes(buf[b0 + 22 : b1])
