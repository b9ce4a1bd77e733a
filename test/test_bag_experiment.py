"""Closed-loop runs through the real nodes (lock-step), recorded, evaluated, replayed.

* `experiment --launch` records a run whose metrics (and traces) equal the core simulator's on
  the same scenario: lock-step makes the node loop the simulator's loop sample for sample, the
  driver is seeded like the simulator, and the fault step sits at the sample it was applied.
* `experiment` against nodes that already run (ros_harness starts them) records a run whose
  metrics are close to the simulator's (its idle history before t0 differs).
* `replay` feeds the recorded run to a fresh eta_monitor, which detects the fault again.
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from ros_harness import NodeProcess, RosHarness, allocate_domain_id, ros_env

from servo_fts.bagfile import cdr as decode
from servo_fts.bagfile.reader import BagReader
from servo_fts.experiments.analyze import load_run, metrics_of_run, simulate_run

ROOT = Path(__file__).resolve().parents[1]
# Lock-step, launched nodes: the recorded loop is the simulator's loop, so the tolerance is float noise.
TIGHT = 1e-9


def _py(*args: str) -> list[str]:
    return [sys.executable, "-m", *args]


@pytest.fixture(scope="module")
def launched_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("exp")
    lease = allocate_domain_id()
    env = ros_env(lease.domain)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    try:
        out = subprocess.run(_py("servo_fts.experiments.cli", "--law", "adftsmc2", "--setpoint", "1200", "--eta", "0.8",
                                 "--eta-at", "0.5", "--duration", "1.0", "--launch", "-o", str(tmp / "run")),
                             env=env, capture_output=True, text=True, timeout=150, start_new_session=True)
    finally:
        lease.release()
    assert out.returncode == 0, out.stderr[-3000:]
    return tmp / "run", env, tmp


def test_launched_lockstep_run_equals_the_simulator(launched_run) -> None:
    bag, _, _ = launched_run
    run = load_run(bag)
    assert run.law == "adftsmc2" and run.setpoint == 1200.0 and run.lockstep
    assert run.traces["t"].size == 1000
    assert run.fault_times == [0.5]  # lock-step: fault.at puts it on its exact sample
    sim_traces, sim_metrics = simulate_run(run)
    for k in ("y", "u", "s", "s_dot", "eta_hat"):
        scale = max(1.0, float(np.abs(sim_traces[k]).max()))
        np.testing.assert_allclose(run.traces[k], sim_traces[k], rtol=0, atol=TIGHT * scale)
    ours = metrics_of_run(run)
    for k, v in sim_metrics.items():
        assert (math.isnan(v) and math.isnan(ours[k])) or abs(ours[k] - v) <= TIGHT * max(1.0, abs(v)), (k, ours[k], v)
    assert ours["settling_time"] > 0 and ours["eta_final"] > 0.3  # the estimate moves toward the injected 0.8


def test_launched_run_is_a_standard_bag(launched_run) -> None:
    from rosbags.highlevel import AnyReader

    bag, _, _ = launched_run
    with BagReader(bag) as r:
        exp = r.experiment
        assert exp["experiment"]["scenario"]["law"] == "adftsmc2" and exp["servo_fts_version"]
        assert r.events["applied"][0]["values"] == {"fault.at": 0.5, "fault.eta": 0.8}  # sent ahead, applied at 0.5 s
        counts = {t: e.count for t, e in r.topics.items()}
    with AnyReader([bag]) as ar:
        assert {c.topic: c.msgcount for c in ar.connections} == counts
    assert counts["/controller_signals"] >= 1000


def test_analyze_writes_tables_and_figures(launched_run) -> None:
    bag, env, tmp = launched_run
    out = subprocess.run(_py("servo_fts.experiments.analyze", str(bag), "-o", str(tmp / "an"), "--sim"), env=env,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    import csv

    rows = list(csv.DictReader(open(tmp / "an" / "metrics.csv")))
    assert len(rows) == 1 and rows[0]["law"] == "adftsmc2" and rows[0]["thesis_section"] == "5.2.2"
    assert float(rows[0]["settling_time"]) == pytest.approx(float(rows[0]["sim_settling_time"]), abs=1e-9)
    assert "| run |" in (tmp / "an" / "metrics.md").read_text()
    png = tmp / "an" / "figures" / "run.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_replay_feeds_a_fresh_eta_monitor(launched_run, tmp_path: Path) -> None:
    bag, _, _ = launched_run
    lease = allocate_domain_id()
    env = ros_env(lease.domain)
    env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
    procs = []
    try:
        mon = NodeProcess(_py("servo_fts.nodes.eta_monitor"), env, tmp_path / "eta_monitor.log")
        topics = ["fault_detected", "eta_hat_rls", "eta_hat", "applied_voltage", "joint_states"]
        rec = NodeProcess(_py("servo_fts.rostools.record", "-o", str(tmp_path / "replayed"), "--no-params",
                              "--topics", *topics), env, tmp_path / "record.log")
        procs += [mon, rec]
        out = subprocess.run(_py("servo_fts.rostools.replay", str(bag), "--topics", "eta_hat", "applied_voltage",
                                 "joint_states", "--rate", "2", "--wait-for-subscribers", "20",
                                 "--min-subscribers", "2"),  # eta_monitor and the recorder
                             env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr
        rec.kill(signal.SIGINT)
        assert rec.proc.wait(20) == 0, rec.output()
    finally:
        for p in procs:
            p.stop()
        lease.release()
    with BagReader(bag) as orig, BagReader(tmp_path / "replayed") as r:
        for t in ("/eta_hat", "/applied_voltage", "/joint_states"):
            assert r.topics[t].count == orig.topics[t].count, t  # every replayed message arrived
        detected = decode.boolean(r.scan(["/fault_detected"])["/fault_detected"])
    assert detected.any() and not detected[0]


def test_experiment_against_running_nodes(tmp_path: Path) -> None:
    with RosHarness(tmp_path) as h:
        h.start("driver", params={"lockstep": True}, installed=False)
        h.start("controller", params={"gain_set": "retuned"}, installed=False)
        env = dict(h.env)
        env["PYTHONPATH"] = f"{ROOT}{os.pathsep}{env.get('PYTHONPATH', '')}"
        out = subprocess.run(_py("servo_fts.experiments.cli", "--law", "adftsmc2", "--setpoint", "1200", "--eta", "0.5",
                                 "--eta-at", "0.3", "--duration", "1.0", "-o", str(tmp_path / "run")),
                             env=env, capture_output=True, text=True, timeout=120)
        assert out.returncode == 0, out.stderr[-3000:] + h.logs()
        # The rig is left as found: the fault the experiment switched on is off again.
        assert h.client.get_parameters("/driver", ["fault.eta"])["fault.eta"] == 0.0
    run = load_run(tmp_path / "run")
    with BagReader(tmp_path / "run") as r:
        params = r.experiment["parameters"]
    assert params["/controller"]["controller_type"] == "adftsmc2" and "/driver" in params
    assert run.traces["t"][0] == 0.0 and run.traces["r"][-1] == 1200.0
    ours = metrics_of_run(run)
    _, sim = simulate_run(run)
    # Same law, gains, plant and schedule; only the history before t0 (idle loop at 0 rpm) and the
    # tacho noise realisation differ from the simulator's fresh start.
    assert abs(ours["settling_time"] - sim["settling_time"]) < 0.02
    assert abs(ours["mean_speed_ss"] - sim["mean_speed_ss"]) < 2.0
    assert abs(ours["eta_final"] - sim["eta_final"]) < 0.05
