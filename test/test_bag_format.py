"""Bag format, offline reading, reindex and the tools' error handling (no DDS involved)."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64, Float64MultiArray, MultiArrayDimension

from servo_fts.bag import decode
from servo_fts.bag.errors import BagError
from servo_fts.bag.reader import BagReader
from servo_fts.bag.reindex import reindex
from servo_fts.bag.topics import SIGNAL_NAMES, TOPICS, default_offered_qos
from servo_fts.bag.writer import BagWriter

ROOT = Path(__file__).resolve().parents[1]
T0 = 1_700_000_000_000_000_000


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    return env


def run_tool(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", *args], env=_env(), capture_output=True, text=True, timeout=120)


def _js(k: int) -> JointState:
    m = JointState(name=["pms_motor"], position=[0.01 * k], velocity=[0.5 * k], effort=[])
    m.header.stamp.sec, m.header.stamp.nanosec = k // 1000, (k % 1000) * 1_000_000
    return m


def _sig(k: int) -> Float64MultiArray:
    m = Float64MultiArray(data=[float(k + i) for i in range(len(SIGNAL_NAMES))])
    m.layout.dim = [MultiArrayDimension(label=",".join(SIGNAL_NAMES), size=9, stride=9)]
    return m


def write_bag(path: Path, n: int = 2000, chunk_size: int = 256 * 1024, experiment: dict | None = None) -> Path:
    """A bag as the recorder writes it: our topics at 1 kHz, n samples."""
    w = BagWriter(path, chunk_size=chunk_size, experiment=experiment or {"law": "adftsmc2", "test": True})
    ch = {t: w.add_topic(t, TOPICS[t], [default_offered_qos(t)])
          for t in ("/joint_states", "/voltage_command", "/controller_signals", "/fault_detected")}
    for k in range(n):
        ts = T0 + k * 1_000_000
        w.write(ch["/joint_states"], ts, serialize_message(_js(k)), ts)
        w.write(ch["/voltage_command"], ts + 1, serialize_message(Float64(data=k * 0.25)), ts)
        w.write(ch["/controller_signals"], ts + 2, serialize_message(_sig(k)), ts)
        w.write(ch["/fault_detected"], ts + 3, serialize_message(Bool(data=k % 3 == 0)), ts)
    w.close()
    return path


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    return write_bag(tmp_path_factory.mktemp("fmt") / "bag")


def test_layout_and_metadata(bag: Path) -> None:
    assert sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap", "metadata.yaml"]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap" and info["ros_distro"] == "jazzy"
    assert info["message_count"] == 8000 and info["relative_file_paths"] == ["bag_0.mcap"]
    assert info["files"][0]["message_count"] == 8000
    assert info["starting_time"]["nanoseconds_since_epoch"] == T0
    assert info["duration"]["nanoseconds"] == 1999 * 1_000_000 + 3
    topics = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    js = topics["/joint_states"]
    assert js["message_count"] == 2000 and js["topic_metadata"]["type"] == "sensor_msgs/msg/JointState"
    assert js["topic_metadata"]["serialization_format"] == "cdr"
    assert js["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert js["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    assert '"law": "adftsmc2"' in info["custom_data"]["servo_fts.experiment"]


def test_mcap_records_follow_rosbag2(bag: Path) -> None:
    from mcap.reader import make_reader

    with open(bag / "bag_0.mcap", "rb") as f:
        r = make_reader(f)
        assert r.get_header().profile == "ros2"
        s = r.get_summary()
        assert s.statistics.message_count == 8000 and len(s.chunk_indexes) > 1
        schemas = {x.name: x for x in s.schemas.values()}
        js = schemas["sensor_msgs/msg/JointState"]
        text = js.data.decode()
        assert js.encoding == "ros2msg"
        assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\n" in text and "MSG: builtin_interfaces/Time" in text
        for ch in s.channels.values():
            assert ch.message_encoding == "cdr"
            assert "reliability: reliable" in ch.metadata["offered_qos_profiles"]
        names = {m.name for m in r.iter_metadata()}
        assert {"servo_fts.experiment", "rosbag2"} <= names


def test_three_readers_agree(bag: Path) -> None:
    """Our numpy decoding, mcap + mcap_ros2's decoder and rosbags' AnyReader see the same messages."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    with BagReader(bag) as r:
        s = r.scan()
        ours_js = decode.joint_states(s["/joint_states"])
        ours_u = decode.float64(s["/voltage_command"])
        names, ours_sig = decode.multiarray(s["/controller_signals"])
        ours_b = decode.boolean(s["/fault_detected"])
        assert r.experiment == {"law": "adftsmc2", "test": True}
    assert names == list(SIGNAL_NAMES)
    k = np.arange(2000)
    np.testing.assert_array_equal(ours_js.velocity, 0.5 * k)
    np.testing.assert_allclose(ours_js.stamp, k * 1e-3, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ours_u, 0.25 * k)
    np.testing.assert_array_equal(ours_sig[:, 8], k + 8.0)
    np.testing.assert_array_equal(ours_b, k % 3 == 0)

    mc: dict[str, list] = {}
    with open(bag / "bag_0.mcap", "rb") as f:
        for _, ch, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            mc.setdefault(ch.topic, []).append(msg)
    np.testing.assert_array_equal([m.velocity[0] for m in mc["/joint_states"]], ours_js.velocity)
    np.testing.assert_array_equal([m.data for m in mc["/voltage_command"]], ours_u)
    np.testing.assert_array_equal([list(m.data) for m in mc["/controller_signals"]], ours_sig)

    with AnyReader([bag]) as ar:
        conns = {c.topic: c for c in ar.connections}
        assert conns["/joint_states"].msgcount == 2000
        msgs = ar.messages(connections=[conns["/voltage_command"]])
        vals = [ar.deserialize(raw, c.msgtype).data for c, _, raw in msgs]
    np.testing.assert_array_equal(vals, ours_u)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(allow_nan=False, width=64), min_size=1, max_size=40),
       st.lists(st.text(max_size=12), min_size=0, max_size=3))
def test_joint_state_roundtrip_any_layout(tmp_path_factory, values: list[float], extra_names: list[str]) -> None:
    """Messages whose layout changes from one to the next fall back to per-message decoding, same values."""
    path = tmp_path_factory.mktemp("hyp") / "bag"
    w = BagWriter(path)
    ch = w.add_topic("/joint_states", TOPICS["/joint_states"])
    for i, v in enumerate(values):
        names = [*extra_names[: i % (len(extra_names) + 1)], "pms_motor"]
        m = JointState(name=names, position=[0.0] * len(names), velocity=[0.0] * (len(names) - 1) + [v], effort=[])
        w.write(ch, T0 + i, serialize_message(m))
    w.close()
    with BagReader(path) as r:
        got = decode.joint_states(r.scan()["/joint_states"])
    np.testing.assert_array_equal(got.velocity, values)


def _complete_chunk_messages(data: bytes) -> int:
    """Messages in the chunks that lie completely in `data` (independent count, mcap's StreamReader)."""
    import io

    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    n = 0
    try:
        for rec in StreamReader(io.BytesIO(data), emit_chunks=True).records:
            if isinstance(rec, Chunk):
                n += sum(1 for x in breakup_chunk(rec) if type(x).__name__ == "Message")
    except Exception:  # the truncated tail
        pass
    return n


@pytest.mark.parametrize("cut", [0.3, 0.77, 0.999])
def test_reindex_keeps_every_complete_chunk(tmp_path: Path, cut: float) -> None:
    src = write_bag(tmp_path / "src", n=3000, chunk_size=32 * 1024)
    data = (src / "src_0.mcap").read_bytes()
    killed = tmp_path / "killed"
    killed.mkdir()
    part = data[: int(len(data) * cut)]
    (killed / "killed_0.mcap").write_bytes(part)  # what a SIGKILL leaves: no summary, no footer, no metadata.yaml
    expected = _complete_chunk_messages(part)
    assert expected > 0
    with pytest.raises(BagError, match="reindex"):
        BagReader(killed)
    rep = reindex(killed)
    assert rep.messages == expected and not rep.was_complete
    with BagReader(killed) as r:
        assert r.message_count == expected
        assert r.experiment == {"law": "adftsmc2", "test": True}
        u = decode.float64(r.scan(["/voltage_command"])["/voltage_command"])
    np.testing.assert_array_equal(u, 0.25 * np.arange(u.size))  # a prefix, nothing reordered or corrupted
    from rosbags.highlevel import AnyReader

    with AnyReader([killed]) as ar:
        assert sum(c.msgcount for c in ar.connections) == expected


def test_reindex_of_a_complete_bag_only_rewrites_metadata(tmp_path: Path, bag: Path) -> None:
    b = tmp_path / "b"
    shutil.copytree(bag, b)
    (b / "metadata.yaml").unlink()
    rep = reindex(b)
    assert rep.was_complete and rep.messages == 8000
    assert yaml.safe_load((b / "metadata.yaml").read_text())["rosbag2_bagfile_information"]["message_count"] == 8000


# -- bad input: a clear message, a non-zero exit, no traceback ---------------------------------
def _assert_clean_failure(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode != 0, proc.stdout + proc.stderr
    assert "Traceback" not in proc.stderr, proc.stderr
    for n in needles:
        assert n in proc.stderr, proc.stderr


def test_errors_missing_and_truncated_bags(tmp_path: Path, bag: Path) -> None:
    _assert_clean_failure(run_tool("servo_fts.bag.analyze", str(tmp_path / "nope"), "-o", str(tmp_path / "o")),
                          "no bag at")
    cut = tmp_path / "cut"
    cut.mkdir()
    shutil.copy(bag / "metadata.yaml", cut / "metadata.yaml")
    (cut / "bag_0.mcap").write_bytes((bag / "bag_0.mcap").read_bytes()[:50_000])
    _assert_clean_failure(run_tool("servo_fts.bag.analyze", str(cut), "-o", str(tmp_path / "o")),
                          "truncated", "reindex")
    _assert_clean_failure(run_tool("servo_fts.bag.replay", str(cut)), "truncated")
    nomcap = tmp_path / "nomcap"
    nomcap.mkdir()
    (nomcap / "x.txt").write_text("hello")
    _assert_clean_failure(run_tool("servo_fts.bag.reindex", str(nomcap)), "no .mcap")
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    _assert_clean_failure(run_tool("servo_fts.bag.reindex", str(junk)), "not an MCAP file")


def test_error_bag_from_another_program(tmp_path: Path) -> None:
    """A rosbag2 MCAP bag written by rosbags (not us), with other topics: readable, but not evaluable."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    String = ts.types["std_msgs/msg/String"]
    path = tmp_path / "foreign"
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection("/chatter", String.__msgtype__, typestore=ts)
        for i in range(5):
            w.write(c, T0 + i, ts.serialize_cdr(String(data=f"hi {i}"), String.__msgtype__))
    with BagReader(path) as r:
        assert r.topics["/chatter"].count == 5 and r.experiment is None
    proc = run_tool("servo_fts.bag.analyze", str(path), "-o", str(tmp_path / "o"))
    _assert_clean_failure(proc, "none of the servo_fts topics", "/chatter")


def test_errors_of_record_options(tmp_path: Path, bag: Path) -> None:
    _assert_clean_failure(run_tool("servo_fts.bag.record", "-o", str(tmp_path / "x"), "--topics", "joint_state"),
                          "unknown topic 'joint_state'")
    _assert_clean_failure(run_tool("servo_fts.bag.record", "-o", str(bag)), "already exists", "--overwrite")
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    _assert_clean_failure(run_tool("servo_fts.bag.record", "-o", str(blocker / "bag")), "cannot create bag directory")
    _assert_clean_failure(run_tool("servo_fts.bag.analyze", str(bag), "-o", str(blocker / "out")),
                          "cannot create output directory")
    _assert_clean_failure(run_tool("servo_fts.bag.replay", str(bag), "--topics", "nothere"), "no topic /nothere")
    notbag = tmp_path / "notbag"
    notbag.mkdir()
    (notbag / "data.csv").write_text("1,2\n")
    _assert_clean_failure(run_tool("servo_fts.bag.record", "-o", str(notbag), "--overwrite"), "not a bag directory")
    assert (notbag / "data.csv").exists()  # --overwrite never deletes something that is not a bag
