"""`reindex`: make a bag readable again after its recorder was killed (SIGKILL, power loss).

A killed recorder leaves an .mcap without summary and footer (and no metadata.yaml). Every
chunk that reached the disk completely is kept: the file is scanned record by record, each
complete chunk (CRC checked when it has one) is opened, and its schemas, channels and messages,
plus the metadata records (the experiment configuration), are written to a fresh, finished
MCAP file; metadata.yaml is regenerated from it. The open chunk at the moment of the kill (at
most `chunk_size` bytes or `flush_interval` s of data) is what is lost. The original file is
kept beside it as `<file>.truncated` unless --no-backup.

    reindex BAG [--no-backup]
"""

from __future__ import annotations

import argparse
import json
import struct
from dataclasses import dataclass
from pathlib import Path

import yaml

from servo_fts.bag import mcapfmt as fmt
from servo_fts.bag.errors import BagError, cli
from servo_fts.bag.writer import (
    EXPERIMENT_RECORD,
    METADATA_FILE,
    ROSBAG2_RECORD,
    BagWriter,
    metadata_document,
    write_metadata_yaml,
)


@dataclass
class ReindexReport:
    bag: Path
    chunks_kept: int
    messages: int
    bytes_dropped: int
    was_complete: bool

    def __str__(self) -> str:
        if self.was_complete:
            return f"{self.bag}: MCAP file was complete; regenerated {METADATA_FILE} ({self.messages} messages)"
        return (f"{self.bag}: recovered {self.messages} messages in {self.chunks_kept} complete chunks; "
                f"dropped {self.bytes_dropped} bytes of incomplete data at the end")


def _find(path: Path) -> tuple[Path, Path]:
    if not path.exists():
        raise BagError(f"no bag at {path}: no such file or directory")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(f"{path} is not an .mcap file")
        return path.parent, path
    meta = path / METADATA_FILE
    files: list[Path] = []
    if meta.is_file():
        try:
            info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
            files = [path / Path(f).name for f in info.get("relative_file_paths", [])]
        except (yaml.YAMLError, TypeError, KeyError):
            files = []
    files = [f for f in files if f.is_file()] or sorted(path.glob("*.mcap"))
    if not files:
        raise BagError(f"{path} holds no .mcap file; nothing to reindex")
    if len(files) > 1:
        raise BagError(f"{path} holds {len(files)} .mcap files; reindex one at a time (give the file)")
    return path, files[0]


def _metadata_from_complete(bag_dir: Path, mcap_path: Path) -> ReindexReport:
    from servo_fts.bag.reader import BagReader

    with BagReader(mcap_path) as r:
        topics = r.topics
        exp = r.experiment
        stats = r.statistics or {}
        from servo_fts.bag.writer import TopicInfo, experiment_custom_data

        infos = [TopicInfo(t.name, t.type, t.offered_qos_profiles or [], t.type_description_hash, t.count)
                 for t in topics.values()]
        doc = metadata_document(infos, mcap_path.name, int(stats.get("start", 0)), int(stats.get("end", 0)),
                                experiment_custom_data(exp))
        n = r.message_count
    write_metadata_yaml(bag_dir, doc)
    return ReindexReport(bag_dir, 0, n, 0, True)


def reindex(path: str | Path, backup: bool = True) -> ReindexReport:
    bag_dir, mcap_path = _find(Path(path))
    with open(mcap_path, "rb") as f:
        data = f.read()
    if len(data) < 8 or data[:8] != fmt.MAGIC:
        raise BagError(f"{mcap_path} is not an MCAP file (bad or missing magic)")
    if fmt.has_footer(data):
        return _metadata_from_complete(bag_dir, mcap_path)

    view = memoryview(data)
    schemas: dict[int, fmt.Schema] = {}
    channels: dict[int, fmt.Channel] = {}
    metadata: list[tuple[str, dict[str, str]]] = []
    messages: list[tuple[int, int, int, int, bytes]] = []  # channel, seq, log, pub, data
    chunks = 0
    good_end = 8

    def take(op: int, body: memoryview) -> None:
        if op == fmt.OP_SCHEMA:
            s = fmt.parse_schema(body)
            schemas.setdefault(s.id, s)
        elif op == fmt.OP_CHANNEL:
            c = fmt.parse_channel(body)
            channels.setdefault(c.id, c)
        elif op == fmt.OP_MESSAGE:
            cid, seq, log_t, pub_t = fmt.MSG_HEADER.unpack_from(body, 0)
            messages.append((cid, seq, log_t, pub_t, bytes(body[22:])))

    for op, b0, b1 in fmt.iter_records(view, 8):
        try:
            if op == fmt.OP_CHUNK:
                if not fmt.chunk_crc_ok(view, b0, b1):
                    break
                buf, s, e, _ = fmt.chunk_records(view, b0, b1)
                inner = [(op2, buf[c0:c1]) for op2, c0, c1 in fmt.iter_records(buf, s, e)]
                for op2, body in inner:
                    take(op2, body)
                chunks += 1
            elif op == fmt.OP_METADATA:
                metadata.append(fmt.parse_metadata(view[b0:b1]))
            elif op in (fmt.OP_SCHEMA, fmt.OP_CHANNEL, fmt.OP_MESSAGE):
                take(op, view[b0:b1])
            elif op == fmt.OP_DATA_END:
                good_end = b1
                break
        except (struct.error, fmt.McapFormatError, UnicodeDecodeError, ImportError):
            break  # a damaged record: keep what came before it
        good_end = b1

    backup_path = mcap_path.with_name(mcap_path.name + ".truncated")
    mcap_path.replace(backup_path)
    try:
        experiment = None
        for name, meta in metadata:
            if name == EXPERIMENT_RECORD and "json" in meta:
                experiment = json.loads(meta["json"])
        w = BagWriter(bag_dir, existing_dir=True, file_name=mcap_path.name)
        if experiment is not None:
            w.set_experiment(experiment)
        for name, meta in metadata:
            if name not in (EXPERIMENT_RECORD, ROSBAG2_RECORD):
                w.add_metadata(name, meta)
        new_ids: dict[int, int] = {}
        for cid, ch in sorted(channels.items()):
            schema = schemas.get(ch.schema_id)
            qos_text = ch.metadata.get("offered_qos_profiles", "")
            try:
                qos = yaml.safe_load(qos_text) if qos_text else []
            except yaml.YAMLError:
                qos = []
            new_ids[cid] = w.add_topic(
                ch.topic, schema.name if schema else "", qos if isinstance(qos, list) else [],
                definition=schema.data if schema else b"",
                type_description_hash=ch.metadata.get("topic_type_hash", ""),
            )
        for cid, seq, log_t, pub_t, payload in messages:
            if cid in new_ids:
                w.write(new_ids[cid], log_t, payload, pub_t, seq)
        w.close()
    except BaseException:
        if not (bag_dir / mcap_path.name).exists() or backup_path.exists():
            (bag_dir / mcap_path.name).unlink(missing_ok=True)
            backup_path.replace(mcap_path)
        raise
    if not backup:
        backup_path.unlink()
    return ReindexReport(bag_dir, chunks, len(messages), len(data) - good_end, False)


@cli("reindex")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="reindex", description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", help="bag directory (or its .mcap file)")
    ap.add_argument("--no-backup", action="store_true", help="do not keep the original file as <file>.truncated")
    args = ap.parse_args(argv)
    print(reindex(args.bag, backup=not args.no_backup))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
