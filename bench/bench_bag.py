"""Benchmark of recording and offline analysis (numbers go to docs/bags.md).

    python bench/bench_bag.py [--duration 60] [--rate 1000] [--out out/bench_bag]

1. Recording: `servo_fts.rostools.synthetic` publishes every servo_fts topic at --rate (9 topics per
   period plus /diagnostics at 1 Hz, reliable) for --duration s while `record` runs as its own
   process; then SIGINT. Reported: published vs recorded per topic (drops), the recorder's CPU
   (take thread, writer thread, whole process) and its queue high-water mark.
2. Reading the bag it wrote: rosbags' AnyReader iterating every message raw (connection,
   timestamp, bytes; no deserialisation) is the reference; against it, our analysis path
   (`analyze.load_run` + metrics: only the topics it needs, numpy decoding) and our full decode
   (every message of every topic scanned, all numeric topics decoded), in messages/s of the bag.
   Best of 3 runs each.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env.setdefault("ROS_DOMAIN_ID", str(150 + os.getpid() % 50))
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    return env


def bench_record(out: Path, duration: float, rate: float) -> dict:
    env = _env()
    bag = out / "bag"
    stats = out / "record_stats.json"
    if bag.exists():
        import shutil

        shutil.rmtree(bag)
    rec = subprocess.Popen([sys.executable, "-m", "servo_fts.rostools.record", "-o", str(bag), "--no-params",
                            "--stats-json", str(stats)], env=env, start_new_session=True,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        pub = subprocess.run([sys.executable, "-m", "servo_fts.rostools.synthetic", "--rate", str(rate), "--duration",
                              str(duration), "--wait-subscribers", "1"], env=env, capture_output=True, text=True,
                             timeout=duration + 120)
        if pub.returncode != 0:
            raise SystemExit(f"publisher failed: {pub.stderr}")
        published = json.loads(pub.stdout.strip().splitlines()[-1])
        os.killpg(rec.pid, signal.SIGINT)
        rec.wait(60)
    finally:
        if rec.poll() is None:
            os.killpg(rec.pid, signal.SIGKILL)
            rec.wait()
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    from servo_fts.bagfile.reader import BagReader

    with BagReader(bag) as r:
        recorded = {t: e.count for t, e in r.topics.items()}
    s = json.loads(stats.read_text())
    drops = {t: n - recorded.get(t, 0) for t, n in published["counts"].items()}
    return {
        "duration_s": duration, "rate_hz": rate, "published": published["counts"], "recorded": recorded,
        "dropped": drops, "dropped_total": sum(drops.values()), "messages": sum(recorded.values()),
        "publisher_elapsed_s": published["elapsed_s"], "publisher_cpu_s": published["cpu_s"],
        "recorder_take_cpu_s": s["take_cpu_s"], "recorder_writer_cpu_s": s["writer_cpu_s"],
        "recorder_wall_s": s["wall_s"], "max_queue": s["max_queue"],
        "children_cpu_s": ru.ru_utime + ru.ru_stime,
        "bag_bytes": sum(p.stat().st_size for p in bag.iterdir()), "bag": str(bag),
    }


def _best(fn, n: int = 3) -> float:
    best = float("inf")
    for _ in range(n):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def bench_read(bag: Path) -> dict:
    from rosbags.highlevel import AnyReader

    from servo_fts.bagfile import cdr as decode
    from servo_fts.bagfile.reader import BagReader
    from servo_fts.experiments.analyze import load_run, metrics_of_run

    with BagReader(bag) as r:
        total = r.message_count

    def raw() -> None:
        n = 0
        with AnyReader([bag]) as ar:
            for _ in ar.messages():
                n += 1
        assert n == total, (n, total)

    def analysis() -> None:
        metrics_of_run(load_run(bag))

    def full() -> None:
        with BagReader(bag) as r:
            s = r.scan()
            for series in s.values():
                if series.type == "std_msgs/msg/Float64":
                    decode.float64(series)
                elif series.type == "sensor_msgs/msg/JointState":
                    decode.joint_states(series)
                elif series.type == "std_msgs/msg/Float64MultiArray":
                    decode.multiarray(series)
                elif series.type == "std_msgs/msg/Bool":
                    decode.boolean(series)
                elif series.type == "rosgraph_msgs/msg/Clock":
                    decode.clock(series)

    t_raw, t_an, t_full = _best(raw), _best(analysis), _best(full)
    return {
        "messages": total,
        "rosbags_raw_msgs_per_s": total / t_raw, "analysis_msgs_per_s": total / t_an,
        "full_decode_msgs_per_s": total / t_full,
        "analysis_vs_raw": t_raw / t_an, "full_decode_vs_raw": t_raw / t_full,
        "rosbags_raw_s": t_raw, "analysis_s": t_an, "full_decode_s": t_full,
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--out", default="out/bench_bag")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    res = {"machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}}
    res["record"] = bench_record(out, args.duration, args.rate)
    res["read"] = bench_read(Path(res["record"]["bag"]))
    (out / "bench_bag.json").write_text(json.dumps(res, indent=1))
    r, d = res["record"], res["read"]
    print(f"recording {r['duration_s']:g} s at {r['rate_hz']:g} Hz: {r['messages']} messages, "
          f"dropped {r['dropped_total']}; recorder CPU take {r['recorder_take_cpu_s']:.2f} s + writer "
          f"{r['recorder_writer_cpu_s']:.2f} s over {r['recorder_wall_s']:.1f} s wall; max queue {r['max_queue']}")
    print(f"reading {d['messages']} messages: rosbags raw {d['rosbags_raw_msgs_per_s']:.0f}/s, analysis "
          f"{d['analysis_msgs_per_s']:.0f}/s (x{d['analysis_vs_raw']:.2f}), full decode "
          f"{d['full_decode_msgs_per_s']:.0f}/s (x{d['full_decode_vs_raw']:.2f})")
    print(f"details: {out / 'bench_bag.json'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
