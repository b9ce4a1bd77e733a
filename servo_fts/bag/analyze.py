"""`analyze`: metrics, comparison tables and thesis-style figures from recorded bags (offline).

    analyze BAG [BAG ...] [-o out/analysis] [--no-figures] [--sim]

Per bag: the loop's time series are read from controller_signals (u, s, s_dot, u_eq, u_sw,
eta_hat, x1 = the measured speed the law used, x2, r), put on the time base of joint_states
(header stamps: sim time in lock-step, wall time otherwise; messages are paired by the speed
value they carry, so recording gaps at the start do not shift anything), cropped to the
experiment's window [t0, t0 + duration) and fed to `servo_fts.core.metrics.compute_metrics`.
The injected eta(t) is the scenario's fault schedule with each event at the sample the driver
really applied it (its /diagnostics `fault_changed_at`). With --sim, each run is also simulated
(`servo_fts.core.simulator.simulate`) on the same scenario, event times as really applied.

Writes to the output directory: metrics.csv and metrics.md (one row per bag, with the values
the thesis reports for the same law/set point/eta beside ours), comparison.md (the core
campaign's side-by-side table when the bags cover the chapter-5 matrix), figures/<bag>.png
(speed vs reference, control, surface, surface vs derivative, eta_hat) and
figures/compare_<setpoint>_eta<eta>.png overlaying the laws of one experiment.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from servo_fts.bag import decode
from servo_fts.bag import topics as tps
from servo_fts.bag.errors import BagError, cli
from servo_fts.bag.reader import BagReader
from servo_fts.core.plant import RPM_PER_RAD_S

NEEDED = ("/controller_signals", "/joint_states")
OPTIONAL = ("/diagnostics", "/parameter_events")
TABLE_FIELDS = ("rise_time", "settling_time", "overshoot_pct", "undershoot_pct", "sse_rpm", "band_low",
                "band_high", "band_width", "chattering_index", "iae", "eta_final", "eta_convergence_time")


@dataclasses.dataclass
class Run:
    """One bag's experiment: traces on t in [0, duration) and what it was."""

    bag: Path
    name: str
    traces: dict[str, np.ndarray]
    law: str
    setpoint: float
    eta: float
    gain_set: str
    lockstep: bool
    scenario: Any  # Scenario (with the applied event times) or None for a bag without one
    fault_times: list[float]


# -- reading ----------------------------------------------------------------------------------
def _align(x1: np.ndarray, rpm: np.ndarray) -> int | None:
    """Offset `off` with controller_signals[i] answering joint_states[i + off] (x1 == that speed).

    Either topic may lack messages at the start (recorded after the loop started), so candidate
    offsets come from matching speed values, and the one most samples agree with wins."""
    if x1.size == 0 or rpm.size == 0:
        return None
    votes: dict[int, int] = {}
    for j in np.unique(np.linspace(0, rpm.size - 1, num=min(rpm.size, 25)).astype(int)):
        if not np.isfinite(rpm[j]):
            continue
        for i in np.flatnonzero(x1 == rpm[j])[:5]:
            votes[int(j - i)] = votes.get(int(j - i), 0) + 1
    best, best_frac = None, 0.0
    for off in sorted(votes, key=votes.get, reverse=True)[:5]:
        i0, i1 = max(0, -off), min(x1.size, rpm.size - off)
        if i1 - i0 < 3:
            continue
        frac = float(np.mean(x1[i0:i1] == rpm[i0 + off : i1 + off]))
        if frac > best_frac:
            best, best_frac = off, frac
    return best if best_frac >= 0.9 else None


def _fault_change_times(diag: list[Any]) -> list[float]:
    """The distinct fault_changed_at values the driver reported (sim/backend time of application)."""
    seen: list[float] = []
    for msg in diag:
        for st in msg.status:
            if not st.name.endswith("driver"):
                continue
            for kv in st.values:
                if kv.key == "fault_changed_at":
                    try:
                        v = float(kv.value)
                    except ValueError:
                        continue
                    if math.isfinite(v) and (not seen or abs(v - seen[-1]) > 1e-9):
                        seen.append(v)
    return seen


def _fault_times_from_parameter_events(events: list[Any], pub_ns: np.ndarray, js_pub_ns: np.ndarray,
                                       js_stamp: np.ndarray, dt: float) -> list[float]:
    """When each fault.* change of /driver took effect, in the driver's (sim) time.

    The driver's executor is single-threaded: the set_parameters service (which publishes the
    parameter event) runs to the end before the next step, and that step applies the change at
    its top. So the change is at the start of the step whose joint_states is the first one
    published after the event: its stamp minus one period — unless `fault.at` (set before or
    with it) is later, in which case the driver held the change until then."""
    out: list[float] = []
    at = -1.0
    for msg, t_pub in zip(events, pub_ns, strict=False):
        if msg.node != "/driver":
            continue
        names = {p.name for p in msg.changed_parameters}
        for p in msg.changed_parameters:
            if p.name == "fault.at":
                at = float(p.value.double_value)
        if not any(n.startswith("fault.") and n != "fault.at" for n in names):
            continue
        k = int(np.searchsorted(js_pub_ns, t_pub, side="right"))
        if k < js_stamp.size:
            t = max(float(js_stamp[k]) - dt, at)
            if not out or abs(t - out[-1]) > 1e-9:
                out.append(t)
    return out


def load_run(path: str | Path) -> Run:
    """Read one bag into a Run (raises BagError with the reason when it cannot)."""
    from servo_fts.bag.experiment import spec_from_dict

    with BagReader(path) as r:
        present = r.topics
        missing = [t for t in NEEDED if t not in present]
        if missing:
            ours = [t for t in tps.TOPICS if t in present]
            what = (f"it has none of the servo_fts topics (topics: {', '.join(sorted(present)) or 'none'})"
                    if not ours else f"it lacks {', '.join(missing)}")
            raise BagError(f"{r.path}: cannot evaluate this bag: {what}")
        if present["/controller_signals"].count < 3:
            raise BagError(f"{r.path}: only {present['/controller_signals'].count} controller_signals messages")
        exp = r.experiment or {}
        events = r.events or {}
        series = r.scan([*NEEDED, *[t for t in OPTIONAL if t in present]])
        names, sig = decode.multiarray(series["/controller_signals"])
        js = decode.joint_states(series["/joint_states"])
        diag = decode.deserialize_all(series["/diagnostics"]) if "/diagnostics" in series else []
        pe = series.get("/parameter_events")
        param_events = (decode.deserialize_all(pe), pe.pub_ns) if pe is not None else ([], np.zeros(0))
        js_pub_ns = series["/joint_states"].pub_ns
        sig_log = series["/controller_signals"].log_ns.astype(float) * 1e-9
    col = {n: sig[:, i] for i, n in enumerate(names)}
    if "x1" not in col or "u" not in col:
        raise BagError(f"{path}: controller_signals has no u/x1 columns (labels: {names})")
    spec_d = exp.get("experiment")
    spec = None
    if spec_d:
        try:
            spec = spec_from_dict({**spec_d["scenario"], "lockstep": spec_d.get("lockstep", True),
                                   "gain_set": spec_d.get("gain_set", "retuned")})
        except (ValueError, BagError, KeyError, TypeError) as exc:
            raise BagError(f"{path}: the stored experiment description is invalid: {exc}") from None
    sc = spec.scenario if spec else None
    dt = sc.dt if sc else 1e-3
    rpm = js.velocity * RPM_PER_RAD_S
    off = _align(col["x1"], rpm)
    n = col["x1"].size
    lockstep = spec.lockstep if spec else "/clock" in present
    if off is not None:
        idx = np.arange(n) + off
        ok = (idx >= 0) & (idx < rpm.size)
        k = np.arange(n, dtype=float)
        if lockstep:
            # Lock-step: sample k is at exactly k dt of sim time; the stamps only anchor k = 0
            # (robust to single bad stamps and to joint_states missing from the recording).
            t = float(np.median(js.stamp[idx[ok]] - k[ok] * dt)) + k * dt
            t = np.round(t / dt) * dt
        else:
            t = _match_by_value(col["x1"], rpm, _unwrap_stamps(js.stamp), sig_log)
    elif not lockstep and rpm.size:
        # Real time: the controller may skip samples, so pair each output with its input by value.
        t = _match_by_value(col["x1"], rpm, _unwrap_stamps(js.stamp), sig_log)
    else:
        t = sig_log.copy()
    t0 = float(events.get("t0_ns", 0)) * 1e-9 if events else float(t[0])
    if sc is not None and events and not exp.get("launched_nodes", False) and "r" in col:
        # Against running nodes t0 is when the runner published the set point; the run starts at
        # the first sample the controller computed with it.
        r0 = sc.reference.value_at(0.0)
        k0 = np.flatnonzero((t >= t0 - 1e-9) & (np.abs(col["r"] - r0) < 1e-9))
        if k0.size:
            t0 = float(t[k0[0]])
    duration = sc.duration if sc else float(t[-1] - t0 + dt)
    keep = (t >= t0 - 1e-9) & (t < t0 + duration - 1e-9)
    if np.count_nonzero(keep) < 3:
        raise BagError(f"{path}: fewer than 3 samples in the experiment window")
    tr = {name: col[name][keep] for name in col}
    tr["t"] = np.round((t[keep] - t0) / dt) * dt if lockstep else t[keep] - t0
    tr["y"] = tr.pop("x1")
    # eta(t): the schedule, with each change at the sample the driver applied it.
    fault_times = (_fault_times_from_parameter_events(*param_events, js_pub_ns, js.stamp, dt)
                   or _fault_change_times(diag))
    if lockstep:
        fault_times = [round(ft / dt) * dt for ft in fault_times]
    fault_times = [ft - t0 for ft in fault_times]
    if sc is not None:
        sc_applied = _retime(sc, fault_times)
        tr["eta"] = np.array([sc_applied.faults.state_at(x).eta for x in tr["t"]]) if sc_applied.faults.events \
            else np.full(tr["t"].size, sc_applied.faults.initial.eta)
    else:
        sc_applied = None
    if "eta_hat" in tr and not np.any(np.isfinite(tr["eta_hat"])):
        tr.pop("eta_hat")
    law = sc.law if sc else _param(exp, "/controller", "controller_type", "?")
    setpoint = float(tr["r"][-1]) if "r" in tr else math.nan
    eta = float(tr["eta"][-1]) if "eta" in tr else float(_param(exp, "/driver", "fault.eta", math.nan))
    return Run(Path(path), Path(path).name, tr, law, setpoint, eta, spec.gain_set if spec else "?",
               lockstep, sc_applied, fault_times)


def _match_by_value(x1: np.ndarray, rpm: np.ndarray, stamp: np.ndarray, sig_log: np.ndarray) -> np.ndarray:
    """Time of each controller output = stamp of the joint_states whose speed it used; outputs
    without a recorded input get their receive time, shifted by the median input-to-output delay."""
    lookup = {float(v): j for j, v in enumerate(rpm) if np.isfinite(v)}
    idx = np.array([lookup.get(float(v), -1) for v in x1], dtype=np.int64)
    ok = idx >= 0
    t = np.full(x1.size, np.nan)
    t[ok] = stamp[idx[ok]]
    shift = float(np.median(t[ok] - sig_log[ok])) if ok.any() else 0.0
    t[~ok] = sig_log[~ok] + shift
    return t


def _unwrap_stamps(stamp: np.ndarray) -> np.ndarray:
    """Undo stamps that lost a carried second (nanosec rounded to 1e9 and wrapped to 0)."""
    d = np.diff(stamp)
    fix = np.where((d < -0.5) & (np.abs(d + 1.0) < 0.01), 1.0, 0.0)
    back = np.where((d > 0.5) & (np.abs(d - 1.0) < 0.01) & (np.roll(fix, 1) > 0), -1.0, 0.0)
    return stamp + np.concatenate([[0.0], np.cumsum(fix + back)])


def _param(exp: dict[str, Any], node: str, name: str, default: Any) -> Any:
    return (exp.get("parameters") or {}).get(node, {}).get(name, default)


def _retime(sc: Any, fault_times: list[float]) -> Any:
    """The scenario with its step fault events moved to the times they were really applied."""
    from servo_fts.core.faults import FaultSchedule

    evs = list(sc.faults.events)
    steps = [i for i, e in enumerate(evs) if e.ramp_s == 0.0]
    if not steps or len(fault_times) < len(steps):
        return sc
    for i, ft in zip(steps, fault_times, strict=False):
        evs[i] = dataclasses.replace(evs[i], t=max(0.0, round(ft / sc.dt) * sc.dt))
    return dataclasses.replace(sc, faults=FaultSchedule(tuple(evs), sc.faults.initial))


# -- metrics ----------------------------------------------------------------------------------
def metrics_of_run(run: Run) -> dict[str, float]:
    from servo_fts.core.metrics import compute_metrics

    tr = run.traces
    eh = tr.get("eta_hat")
    m = compute_metrics(tr["t"], tr["r"], tr["y"], tr["u"], eh, tr.get("eta") if eh is not None else None)
    return m.as_dict()


def simulate_run(run: Run) -> tuple[dict[str, np.ndarray], dict[str, float]]:
    """The core simulator on the run's scenario (event times as applied): traces and metrics."""
    from servo_fts.core.metrics import metrics_of
    from servo_fts.core.simulator import simulate

    if run.scenario is None:
        raise BagError(f"{run.bag}: no experiment description stored; cannot simulate it")
    res = simulate(run.scenario)
    return res.as_dict(), metrics_of(res).as_dict()


def thesis_row(law: str, setpoint: float, eta: float) -> dict[str, Any]:
    try:
        from servo_fts.core.thesis_results import reported
    except ImportError:
        return {}
    rep = reported(law, setpoint, round(eta, 6)) if math.isfinite(setpoint) and math.isfinite(eta) else None
    if rep is None:
        return {}
    return {"thesis_section": rep.section,
            "thesis_band": f"{rep.band[0]:g}-{rep.band[1]:g}" if rep.band else "",
            "thesis_settling_time": rep.settling_time, "thesis_sse_rpm": rep.sse_rpm,
            "thesis_overshoot_pct": rep.overshoot_pct, "thesis_speed_ss": rep.speed_ss}


# -- tables and figures -------------------------------------------------------------------------
def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.4g}"
    return str(v)


def write_tables(rows: list[dict[str, Any]], out: Path) -> tuple[Path, Path]:
    cols: list[str] = []
    for row in rows:
        for k in row:
            if k not in cols:
                cols.append(k)
    csv_path = out / "metrics.csv"
    with open(csv_path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols)
        w.writeheader()
        for row in rows:
            w.writerow({k: row.get(k, "") for k in cols})
    show = ["bag", "law", "setpoint", "eta", "settling_time", "overshoot_pct", "sse_rpm", "band_low", "band_high",
            "eta_final", "thesis_band", "thesis_settling_time", "thesis_sse_rpm"]
    show += [c for c in cols if c.startswith("sim_") and c[4:] in ("settling_time", "sse_rpm", "band_width")]
    show = [c for c in show if c in cols]
    md = ["| " + " | ".join(show) + " |", "|" + "---|" * len(show)]
    for row in rows:
        md.append("| " + " | ".join(_fmt(row.get(c)) for c in show) + " |")
    md_path = out / "metrics.md"
    md_path.write_text("# Metrics per bag\n\nUnits: s, %, rpm, V (see servo_fts/core/metrics.py). Columns "
                       "`thesis_*` are the values the thesis reports for the same law, set point and eta.\n\n"
                       + "\n".join(md) + "\n")
    return csv_path, md_path


def _campaign_table(rows: list[dict[str, Any]], runs: list[Run], out: Path) -> Path | None:
    try:
        from servo_fts.core import campaign
    except ImportError:
        return None
    crow = []
    for row, run in zip(rows, runs, strict=False):
        c = {k: row.get(k, math.nan) for k in row}
        c.update(gain_set=run.gain_set, law=run.law, setpoint=float(run.setpoint), eta=float(round(run.eta, 6)),
                 diverged=False, at_limit_pct=float(np.mean(np.abs(run.traces["u"]) >= 2.5 - 1e-9) * 100), error="")
        crow.append(c)
    parts = []
    for gs in sorted({r.gain_set for r in runs}):
        try:
            table = campaign.comparison_table(crow, gs)
        except Exception:
            return None
        if table.count("\n") > 1:
            parts.append(f"## gain set {gs}\n\n{table}\n")
    if not parts:
        return None
    path = out / "comparison.md"
    path.write_text("# Recorded runs beside the thesis's reported results\n\n" + "\n".join(parts))
    return path


def write_figures(runs: list[Run], out: Path, sims: dict[str, dict[str, np.ndarray]]) -> list[Path]:
    from servo_fts.core.figures import plot_comparison, plot_run

    fig_dir = out / "figures"
    fig_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for run in runs:
        title = f"{run.name}: {run.law}, {run.setpoint:g} rpm, eta {run.eta:g}"
        if run.name in sims:
            paths.append(plot_comparison({"recorded": run.traces, "simulated": sims[run.name]}, title,
                                         fig_dir / f"{run.name}.png"))
        else:
            paths.append(plot_run(run.traces, title, fig_dir / f"{run.name}.png"))
    groups: dict[tuple[float, float], list[Run]] = {}
    for run in runs:
        groups.setdefault((run.setpoint, round(run.eta, 6)), []).append(run)
    for (sp, eta), group in sorted(groups.items()):
        laws = {r.law for r in group}
        if len(laws) > 1:
            paths.append(plot_comparison({r.law: r.traces for r in group}, f"{sp:g} rpm, eta {eta:g}",
                                         fig_dir / f"compare_{sp:g}rpm_eta{eta:g}.png"))
    return paths


def analyze_bags(bags: Sequence[str | Path], out: str | Path, figures: bool = True, sim: bool = False,
                 progress: bool = True) -> Path:
    """Evaluate `bags` into directory `out`; returns the path of metrics.md."""
    from tqdm import tqdm

    if not bags:
        raise BagError("no bags given")
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise BagError(f"cannot create output directory {out}: {exc.strerror}") from None
    runs, rows, sims = [], [], {}
    for bag in tqdm(list(bags), desc="analyze", unit="bag", disable=not progress or len(bags) < 2, file=sys.stderr):
        run = load_run(bag)
        row: dict[str, Any] = {"bag": run.name, "law": run.law, "gain_set": run.gain_set, "setpoint": run.setpoint,
                               "eta": run.eta, "mode": "lockstep" if run.lockstep else "realtime",
                               "samples": int(run.traces["t"].size),
                               "fault_applied_at": ";".join(f"{x:.4f}" for x in run.fault_times)}
        row.update(metrics_of_run(run))
        if sim:
            traces, m = simulate_run(run)
            sims[run.name] = traces
            row.update({f"sim_{k}": v for k, v in m.items() if k in TABLE_FIELDS})
        row.update(thesis_row(run.law, run.setpoint, run.eta))
        runs.append(run)
        rows.append(row)
    _, md = write_tables(rows, out)
    _campaign_table(rows, runs, out)
    if figures:
        write_figures(runs, out, sims)
    return md


@cli("analyze")
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="analyze", description="Metrics, tables and figures from servo_fts bags.")
    ap.add_argument("bags", nargs="+", help="bag directories (or .mcap files)")
    ap.add_argument("-o", "--output", default="out/analysis", help="output directory (default out/analysis)")
    ap.add_argument("--no-figures", action="store_true")
    ap.add_argument("--sim", action="store_true", help="also simulate each run's scenario and compare")
    args = ap.parse_args(argv)
    md = analyze_bags(args.bags, args.output, figures=not args.no_figures, sim=args.sim)
    print(f"analyze: wrote {md}, {md.with_name('metrics.csv')}"
          + ("" if args.no_figures else f" and figures in {md.parent / 'figures'}"))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
