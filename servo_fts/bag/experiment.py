"""`experiment`: run one scripted experiment against the nodes and record it; or the campaign.

    experiment --scenario exp.yaml -o out/run1            # against running nodes
    experiment --law adftsmc2 --setpoint 1200 --eta 0.8 --eta-at 1.0 --duration 3 --launch -o out/run1
    experiment --campaign --out-dir out/campaign [--laws smc_sign,adftsmc1,adftsmc2]

The description is a `servo_fts.core.scenario.Scenario` (YAML file with its fields, validated by
`Scenario.from_dict`; or CLI flags) plus how to run it: `lockstep` (driver one step per command,
sim time) and `gain_set`.

One experiment:
1. against running nodes: law, gains, u_limit and the initial set point are set on /controller,
   the initial faults on /driver, through their set_parameters services (as `ros2 param set`);
   with --launch: driver, controller and eta_monitor are started here with those parameters (and
   lock-step, seed, rate), so the run starts at sample 0 exactly like `simulate`.
2. the in-process recorder subscribes to every topic; the run waits until joint_states flows.
3. the time origin t0 is the joint_states stamp when the initial set point took effect (0 with
   --launch); set-point events are published on setpoint_rpm and fault events set as fault.*
   parameters of /driver when the stamp passes t0 + t (ramps in 10 ms steps); the times they
   were really applied are stored in the bag (metadata "servo_fts.events").
4. at t0 + duration the recording stops (and launched nodes are stopped).

The campaign runs the chapter-5 matrix (laws x set points {1200, 1800} x eta {0, .5, .8, 1},
step at t = 0, constant eta, 2 s at 1 kHz) through freshly launched nodes in lock-step mode, one
bag per run, with a progress bar, and then analyses the bags (see `analyze`).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path
from typing import Any

from servo_fts.bag import topics as tps
from servo_fts.bag.errors import BagError, cli
from servo_fts.core.faults import FaultState
from servo_fts.core.gainsets import read_yaml
from servo_fts.core.plant import PMSParams, SensorParams
from servo_fts.core.scenario import Scenario

CAMPAIGN_LAWS = ("smc_sign", "adftsmc1", "adftsmc2")
READY_TIMEOUT = 20.0


# -- the description ---------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class ExperimentSpec:
    scenario: Scenario
    lockstep: bool = True
    gain_set: str = "retuned"


def _plain(v: Any) -> Any:
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else v
    return v


def scenario_to_dict(sc: Scenario) -> dict[str, Any]:
    """A Scenario as plain data that `Scenario.from_dict` reads back to an equal Scenario."""
    d: dict[str, Any] = {
        "law": sc.law,
        "gains": {k: _plain(v) for k, v in dataclasses.asdict(sc.gains).items()},
        "plant": dataclasses.asdict(sc.plant),
        "sensor": dataclasses.asdict(sc.sensor),
        "differentiator": dataclasses.asdict(sc.differentiator),
        "reference": [dataclasses.asdict(e) for e in sc.reference.events],
        "faults": {"initial": dataclasses.asdict(sc.faults.initial),
                   "events": [dataclasses.asdict(e) for e in sc.faults.events]},
        "duration": sc.duration,
        "rate_hz": sc.rate_hz,
        "seed": sc.seed,
        "u_limit": sc.u_limit,
        "name": sc.name,
    }
    return d


def spec_to_dict(spec: ExperimentSpec) -> dict[str, Any]:
    return {"scenario": scenario_to_dict(spec.scenario), "lockstep": spec.lockstep, "gain_set": spec.gain_set}


def spec_from_dict(d: dict[str, Any], gain_set: str | None = None) -> ExperimentSpec:
    """Scenario fields plus `lockstep` and `gain_set`; gains not given come from the gain set."""
    from servo_fts.core.gainsets import load_gain_set
    from servo_fts.core.laws import make_gains

    if not isinstance(d, dict):
        raise BagError("experiment description: expected a mapping of scenario fields")
    d = dict(d)
    lockstep = d.pop("lockstep", True)
    if not isinstance(lockstep, bool):
        raise BagError(f"lockstep: expected true or false, got {lockstep!r}")
    gs = d.pop("gain_set", gain_set or "retuned")
    sc = Scenario.from_dict({k: v for k, v in d.items() if k != "gains"} | {"gains": None})
    base = load_gain_set(gs)[sc.law]
    gains = d.get("gains") or {}
    if not isinstance(gains, dict):
        raise BagError("gains: expected a mapping of <gain>: value")
    sc = dataclasses.replace(sc, gains=make_gains(sc.law, gains, base=base))
    return ExperimentSpec(sc, lockstep, gs)


def load_spec(path: str | Path, gain_set: str | None = None) -> ExperimentSpec:
    p = Path(path)
    try:
        doc = read_yaml(p, "scenario file")
    except (FileNotFoundError, ValueError) as exc:
        raise BagError(str(exc)) from None
    if isinstance(doc, dict) and "scenario" in doc and isinstance(doc["scenario"], dict):
        doc = {**doc["scenario"], **{k: v for k, v in doc.items() if k in ("lockstep", "gain_set")}}
    return spec_from_dict(doc, gain_set)


# -- node parameters -------------------------------------------------------------------------
def _param(v: Any) -> Any:
    if isinstance(v, bool) or isinstance(v, str):
        return v
    if isinstance(v, (int, float)):
        return float(v)
    return v


def controller_params(sc: Scenario, with_setpoint: bool = True) -> dict[str, Any]:
    out: dict[str, Any] = {"controller_type": sc.law, "u_limit": float(sc.u_limit)}
    for k, v in dataclasses.asdict(sc.gains).items():
        out[f"{sc.law}.{k}"] = _param(v)
    for k, v in dataclasses.asdict(sc.differentiator).items():
        out[f"differentiator.{k}"] = _param(v)
    if with_setpoint:
        out["setpoint_rpm"] = float(sc.reference.value_at(0.0))
    return out


def fault_params(state: FaultState) -> dict[str, Any]:
    out = {}
    for f in dataclasses.fields(FaultState):
        v = getattr(state, f.name)
        if f.name == "sensor_stuck":
            v = math.nan if v is None else float(v)
        out[f"fault.{f.name}"] = _param(v)
    return out


def driver_params(sc: Scenario, lockstep: bool) -> dict[str, Any]:
    out: dict[str, Any] = {"backend": "sim", "lockstep": lockstep, "rate_hz": float(sc.rate_hz), "seed": int(sc.seed)}
    for prefix, obj, default in (("plant.", sc.plant, PMSParams()), ("sensor.", sc.sensor, SensorParams())):
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            if v != getattr(default, f.name):
                out[prefix + f.name] = _param(v)
    out.update(fault_params(sc.faults.initial))
    return out


def _control_qos() -> Any:
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)


def _diag_senders(rec: Any) -> set[str]:
    """Which servo_fts nodes the recorder has received /diagnostics from."""
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.serialization import deserialize_message

    out = set()
    for raw in list(rec.diagnostics_raw):
        for st in deserialize_message(raw, DiagnosticArray).status:
            out.add(st.name.split(":")[-1].strip())
    return out


def first_sample(sc: Scenario) -> Any:
    """The driver's first joint_states in lock-step (t = 0): its seeded sim backend's first reading."""
    from sensor_msgs.msg import JointState

    from servo_fts.backends import SimBackend

    s = SimBackend(sc.plant, sc.sensor, dt=sc.dt, seed=sc.seed, faults=sc.faults.state_at(0.0)).read()
    js = JointState(name=[tps.JOINT], position=[float(s.position)], velocity=[float(s.velocity)], effort=[])
    js.header.stamp.sec, js.header.stamp.nanosec = 0, 0
    return js


# -- running one ------------------------------------------------------------------------------
@dataclasses.dataclass
class RunResult:
    bag: Path
    events: dict[str, Any]
    stats: Any


def _timeline(sc: Scenario) -> list[tuple[float, str, Any]]:
    """(t, kind, payload) sorted: 'ref' (value) and 'fault' ({param: value}) changes after t = 0."""
    out: list[tuple[float, str, Any]] = []
    for ev in sc.reference.events:
        if ev.t == 0.0 and ev.ramp_s == 0.0:
            continue
        if ev.ramp_s > 0:
            n = max(1, math.ceil(ev.ramp_s / 0.01))
            for i in range(n + 1):
                t = ev.t + ev.ramp_s * i / n
                out.append((t, "ref", None))
        else:
            out.append((ev.t, "ref", None))
    for ev in sc.faults.events:
        if ev.ramp_s > 0:
            n = max(1, math.ceil(ev.ramp_s / 0.01))
            times = [ev.t + ev.ramp_s * i / n for i in range(n + 1)]
        else:
            times = [ev.t]
        for t in times:
            out.append((t, "fault", None))
    out.sort(key=lambda x: x[0])
    return out


def run_experiment(spec: ExperimentSpec, out: str | Path, *, launch: bool = False, overwrite: bool = False,
                   topics: list[str] | None = None, log_dir: str | Path | None = None,
                   with_eta_monitor: bool = True, quiet: bool = False) -> RunResult:
    """Run `spec` (rclpy must not be initialised by the caller: this owns the context)."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from servo_fts.bag.launch import Launcher, wait_until
    from servo_fts.bag.record import Recorder, base_experiment, fetch_parameters
    from servo_fts.bag.rosutil import ParamClient, init_ros, shutdown_ros

    sc = spec.scenario
    topic_list = tps.select(topics)
    if "/joint_states" not in topic_list:
        raise BagError("an experiment needs joint_states among the recorded topics (it is the run's clock)")
    from servo_fts.bag.writer import prepare_output

    prepare_output(out, overwrite)  # fail before starting anything
    Path(out).rmdir()
    init_ros()
    launcher = Launcher(log_dir or (Path(out).parent / f".{Path(out).name}_logs")) if launch else None
    rec: Recorder | None = None
    node = rclpy.create_node("servo_fts_experiment", start_parameter_services=False)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    pc = ParamClient(node, ex)
    events: dict[str, Any] = {"applied": []}
    restore: dict[str, Any] | None = None  # running nodes: the driver's fault.* as found, put back after
    setpoint_pub = None
    try:
        setpoint_pub = node.create_publisher(Float64, "setpoint_rpm", 10)
        exp = base_experiment(topic_list, {"recorded_by": "servo_fts experiment", "experiment": spec_to_dict(spec),
                                           "launched_nodes": launch})
        if launch:
            # Recorder first; then the nodes. In lock-step the driver is told not to re-publish its
            # first sample for 10 s, so the loop cannot start before everything is matched: this
            # process then sends that first sample itself (the seeded sim backend makes it exactly the
            # driver's) and sample 0 of every topic is recorded, like sample 0 of `simulate`.
            rec = Recorder(out, topic_list, overwrite=overwrite, experiment=exp)
            rec.start()
            dparams = driver_params(sc, spec.lockstep)
            if spec.lockstep:
                dparams["lockstep_republish_s"] = 10.0
            launcher.start("driver", dparams)
            launcher.start("controller", controller_params(sc, with_setpoint=spec.lockstep))
            if with_eta_monitor:
                launcher.start("eta_monitor", {"rate_hz": float(sc.rate_hz)})
            wanted = ["/joint_states", "/applied_voltage", "/controller_signals", "/voltage_command", "/eta_hat"]
            if spec.lockstep and "/clock" in topic_list:
                wanted.append("/clock")
            if with_eta_monitor:
                wanted += ["/eta_hat_rls", "/fault_detected"]
            wanted = [t for t in wanted if t in topic_list]
            if not wait_until(lambda: rec.wait_matched(wanted, 0.05), READY_TIMEOUT, check=launcher.check):
                raise BagError(f"the launched nodes did not come up within {READY_TIMEOUT} s")
            # Reader-side matching is not enough: a writer only sends once *its* participant has
            # discovered the recorder. /diagnostics from a node proves that for the node.
            senders = {"driver", "controller"} | ({"eta_monitor"} if with_eta_monitor else set())
            if "/diagnostics" in topic_list and not wait_until(lambda: senders <= _diag_senders(rec),
                                                               READY_TIMEOUT, check=launcher.check):
                raise BagError(f"no /diagnostics from {sorted(senders - _diag_senders(rec))} "
                               f"within {READY_TIMEOUT} s")
            if spec.lockstep:
                kick = node.create_publisher(JointState, "joint_states", _control_qos())
                readers = 2 + (1 if with_eta_monitor else 0)  # controller, recorder, eta_monitor
                if not wait_until(lambda: kick.get_subscription_count() >= readers, READY_TIMEOUT,
                                  check=launcher.check):
                    raise BagError("the controller did not subscribe to joint_states")
                kick.publish(first_sample(sc))
                t0_ns = 0
            if not wait_until(lambda: rec.js_count > 1, READY_TIMEOUT, check=launcher.check):
                raise BagError(f"no joint_states within {READY_TIMEOUT} s of starting the driver")
            if not spec.lockstep:
                setpoint_pub.publish(Float64(data=float(sc.reference.value_at(0.0))))
                t0_ns = rec.last_stamp_ns
            events["t0_ns"] = t0_ns
        else:
            found = pc.get_all("/driver") or {}
            restore = {k: found[k] for k in fault_params(sc.faults.initial) if k in found}
            pc.set("/controller", controller_params(sc, with_setpoint=False))
            pc.set("/driver", fault_params(sc.faults.initial))
            exp["parameters"] = fetch_parameters(node, ex)
            rec = Recorder(out, topic_list, overwrite=overwrite, experiment=exp)
            rec.start()
            if not wait_until(lambda: rec.js_count > 10, READY_TIMEOUT):
                raise BagError(f"joint_states is not flowing (no driver running?) after {READY_TIMEOUT} s")
            rec.wait_matched(["/controller_signals"], 2.0)
            setpoint_pub.publish(Float64(data=float(sc.reference.value_at(0.0))))
            t0_ns = rec.last_stamp_ns
            events["t0_ns"] = t0_ns
        events["mode"] = "lockstep" if spec.lockstep else "realtime"
        timeline = _timeline(sc)
        end_ns = t0_ns + round(sc.duration * 1e9)
        k = 0
        last_state = sc.faults.initial
        prev_fault_t = 0.0  # lock-step: the next fault is sent once the previous one is due
        while True:
            now = rec.last_stamp_ns
            if now >= end_ns:
                break
            t_rel = (now - t0_ns) * 1e-9
            # In lock-step a fault goes out ahead, with fault.at, as soon as the previous one is due,
            # so the driver applies it on its exact sample however late this process sees the clock;
            # a set point (a topic) and everything in real time go out when their time has come.
            while k < len(timeline) and (
                prev_fault_t if spec.lockstep and timeline[k][1] == "fault" else timeline[k][0]
            ) <= t_rel + 1e-12:
                t_ev, kind, _ = timeline[k]
                if kind == "ref":
                    value = sc.reference.value_at(t_ev)
                    setpoint_pub.publish(Float64(data=float(value)))
                    events["applied"].append({"t": t_ev, "kind": "setpoint", "value": value,
                                              "stamp_ns": rec.last_stamp_ns})
                else:
                    state = sc.faults.state_at(t_ev)
                    changed = {k2: v for k2, v in fault_params(state).items()
                               if v != fault_params(last_state)[k2]
                               and not (isinstance(v, float) and math.isnan(v)
                                        and math.isnan(fault_params(last_state)[k2]))}
                    before = rec.last_stamp_ns
                    if spec.lockstep:
                        # fault.at first: the driver applies what follows it at that time.
                        changed = {"fault.at": t0_ns * 1e-9 + t_ev, **changed}
                        prev_fault_t = t_ev
                    pc.set("/driver", changed)
                    last_state = state
                    events["applied"].append({"t": t_ev, "kind": "fault", "values": changed,
                                              "stamp_ns": before, "acked_stamp_ns": rec.last_stamp_ns})
                k += 1
            if launcher is not None:
                launcher.check()
            time.sleep(0.0005)  # the clock is the recorder's latest joint_states stamp
        if launcher is not None:
            launcher.procs["driver"].stop()  # the loop stops here; nothing after it is recorded
        rec.set_events(events)
        stats = rec.stop()
        bag = rec.path
        rec = None
        if not quiet:
            print(f"experiment: recorded {stats.written} messages to {bag}", file=sys.stderr)
        return RunResult(bag, events, stats)
    finally:
        if rec is not None:
            try:
                rec.stop()
            except BagError:
                pass
        if launcher is None and setpoint_pub is not None:
            # Against running nodes (a rig): leave the motor at rest and the faults as found, also
            # after an error mid-run, rather than at the experiment's last set point and fault.
            setpoint_pub.publish(Float64(data=0.0))
            if restore:
                try:
                    pc.set("/driver", restore)
                except BagError as exc:
                    print(f"experiment: could not restore the driver's faults: {exc}", file=sys.stderr)
        if launcher is not None:
            launcher.stop()
        ex.shutdown()
        node.destroy_node()
        shutdown_ros()


def run_launched(spec: ExperimentSpec, out: str | Path, attempts: int = 3, **kw: Any) -> RunResult:
    """`run_experiment(launch=True)`, repeated (up to `attempts`) while DDS discovery made the
    recording miss the start of the loop (joint_states or controller_signals short of one per
    sample); the bag of the last attempt is kept either way."""
    n = spec.scenario.n_steps
    res = None
    for i in range(attempts):
        res = run_experiment(spec, out, launch=True, **{**kw, "overwrite": kw.get("overwrite", False) or i > 0})
        got = {t: res.stats.received.get(t, 0) for t in ("/joint_states", "/controller_signals")}
        if all(v >= n for v in got.values()) or not spec.lockstep:
            return res
        print(f"experiment: warning: attempt {i + 1} recorded {got} for {n} samples; running it again",
              file=sys.stderr)
    return res


# -- the campaign -----------------------------------------------------------------------------
def campaign_specs(laws: list[str], setpoints: list[float], etas: list[float], gain_set: str,
                   duration: float, seed: int = 0) -> list[tuple[str, ExperimentSpec]]:
    from servo_fts.core.campaign import matrix, scenario_of

    out = []
    for rs in matrix(laws=laws, setpoints=setpoints, etas=etas, gain_sets=[gain_set], duration=duration, seed=seed):
        name = f"{rs.law}_{rs.setpoint:g}rpm_eta{rs.eta:g}"
        out.append((name, ExperimentSpec(scenario_of(rs), True, gain_set)))
    return out


def run_campaign(out_dir: Path, specs: list[tuple[str, ExperimentSpec]], overwrite: bool = False,
                 progress: bool = True) -> list[Path]:
    from tqdm import tqdm

    out_dir.mkdir(parents=True, exist_ok=True)
    bags = []
    bar = tqdm(specs, desc="campaign", unit="run", disable=not progress, file=sys.stderr)
    for name, spec in bar:
        bar.set_postfix_str(name)
        res = run_launched(spec, out_dir / name, overwrite=overwrite, log_dir=out_dir / ".logs" / name, quiet=True)
        bags.append(res.bag)
    return bags


def _floats(text: str, what: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise BagError(f"{what}: expected comma-separated numbers, got {text!r}") from None


@cli("experiment")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="experiment", description="Run a scripted experiment and record it.",
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--scenario", help="YAML file: Scenario fields (+ lockstep, gain_set)")
    ap.add_argument("--law", help="controller_type (default adftsmc2)")
    ap.add_argument("--setpoint", type=float, help="set point step at t=0 [rpm] (default 1200)")
    ap.add_argument("--eta", type=float, help="magnet load eta switched on at --eta-at (default 0 = none)")
    ap.add_argument("--eta-at", type=float, default=0.0, help="time of the eta step [s] (0 = from the start)")
    ap.add_argument("--duration", type=float, help="run length [s] (default 2)")
    ap.add_argument("--seed", type=int, help="sim tacho noise seed (launched driver)")
    ap.add_argument("--gain-set", default=None, help="thesis | retuned | params file (default retuned)")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--lockstep", dest="lockstep", action="store_true", default=None,
                      help="launched driver in lock-step mode (default)")
    mode.add_argument("--realtime", dest="lockstep", action="store_false", help="launched driver in real time")
    ap.add_argument("--launch", action="store_true", help="start driver, controller, eta_monitor for this run")
    ap.add_argument("-o", "--output", help="bag directory to create")
    ap.add_argument("--overwrite", action="store_true")
    ap.add_argument("--topics", nargs="*", default=None, help="topics to record (default all)")
    ap.add_argument("--campaign", action="store_true", help="run the chapter-5 matrix, one bag per run")
    ap.add_argument("--out-dir", default="out/campaign_bags", help="campaign: where the bags go")
    ap.add_argument("--laws", default=",".join(CAMPAIGN_LAWS), help="campaign: comma-separated laws")
    ap.add_argument("--setpoints", default="1200,1800", help="campaign: set points [rpm]")
    ap.add_argument("--etas", default="0,0.5,0.8,1", help="campaign: eta values")
    ap.add_argument("--no-analyze", action="store_true", help="campaign: do not analyse the bags afterwards")
    args = ap.parse_args(argv)

    if args.campaign:
        from servo_fts.core.laws import LAW_NAMES

        laws = [x.strip() for x in args.laws.split(",") if x.strip()]
        for law in laws:
            if law not in LAW_NAMES:
                raise BagError(f"--laws: unknown law {law!r}, expected some of {LAW_NAMES}")
        specs = campaign_specs(laws, _floats(args.setpoints, "--setpoints"), _floats(args.etas, "--etas"),
                               args.gain_set or "retuned", args.duration or 2.0, args.seed or 0)
        out_dir = Path(args.out_dir)
        bags = run_campaign(out_dir, specs, overwrite=args.overwrite)
        print(f"experiment: {len(bags)} bags in {out_dir}")
        if not args.no_analyze:
            from servo_fts.bag.analyze import analyze_bags

            report = analyze_bags(bags, out_dir / "analysis")
            print(f"experiment: evaluation in {report}")
        return 0

    if args.scenario:
        spec = load_spec(args.scenario, args.gain_set)
    else:
        d: dict[str, Any] = {"law": args.law or "adftsmc2", "reference": float(args.setpoint or 1200.0)}
        if args.eta:
            if args.eta_at > 0:
                d["faults"] = {"events": [{"t": args.eta_at, "name": "eta", "value": args.eta}]}
            else:
                d["faults"] = {"eta": args.eta}
        d["duration"] = args.duration or 2.0
        if args.seed is not None:
            d["seed"] = args.seed
        spec = spec_from_dict(d, args.gain_set)
    if args.lockstep is not None:
        spec = dataclasses.replace(spec, lockstep=args.lockstep)
    if not args.output:
        raise BagError("-o/--output: give the bag directory to create")
    if args.launch:
        run_launched(spec, args.output, overwrite=args.overwrite, topics=args.topics)
    else:
        run_experiment(spec, args.output, overwrite=args.overwrite, topics=args.topics)
    print(f"experiment: bag written to {args.output}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

