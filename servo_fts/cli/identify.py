"""`identify`: the plant's unprinted load terms (J_t, d_k, d_magnet) from what the thesis reports,
or J_t, d_k and the tacho scale of a real rig from a recorded step response.

    identify --from reported [--out params.yaml]
    identify --csv step.csv            # columns t (s), u (V), y (tacho V)
    identify --bag path/to/bag         # a recorded step experiment (applied_voltage, joint_states)
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

from servo_fts.core.identify import identify_from_reported
from servo_fts.core.plant import PMSParams


def _from_series(t: np.ndarray, u: np.ndarray, y_tacho_v: np.ndarray, tacho_guess: float | None) -> dict:
    try:
        from servo_fts.hw.calibrate import calibrate_from_step
    except ImportError as exc:  # pragma: no cover - only when the hw module is absent
        raise SystemExit(f"identify: rig calibration is unavailable: {exc}") from None
    res = calibrate_from_step(t, u, y_tacho_v, PMSParams(), tacho_guess)
    return {k: float(v) for k, v in vars(res).items() if isinstance(v, (int, float))}


def _read_csv(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        data = np.genfromtxt(path, delimiter=",", names=True)
    except OSError:
        raise SystemExit(f"identify: cannot read {path}") from None
    for col in ("t", "u", "y"):
        if data.dtype.names is None or col not in data.dtype.names:
            raise SystemExit(f"identify: {path} needs columns t (s), u (V), y (tacho V); missing {col!r}")
    return data["t"], data["u"], data["y"]


def _read_bag(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    try:
        from servo_fts.bag.reader import read_series
    except ImportError as exc:
        raise SystemExit(f"identify: bag reading is unavailable: {exc}") from None
    s = read_series(path)
    t, u, w = s["t"], s["u_applied"], s["speed_rad_s"]
    # The bag stores the measured speed in SI; express it as the rig's tacho voltage at the
    # nominal 2.5 V per 1000 rpm so the same calibration runs on both sources.
    return t, u, w * 60.0 / (2.0 * np.pi) / 1000.0 * 2.5


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="identify", description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--from", dest="source", choices=["reported"], default="reported",
                     help="identify from the thesis's reported results (default)")
    src.add_argument("--csv", type=Path, help="step response CSV with columns t,u,y (s, V, tacho V)")
    src.add_argument("--bag", type=Path, help="a recorded step-response bag")
    ap.add_argument("--tacho-guess", type=float, default=None, help="tacho scale guess, V per 1000 rpm")
    ap.add_argument("--out", type=Path, help="write the result as YAML (plant parameters)")
    args = ap.parse_args(argv)
    try:
        if args.csv is not None:
            result = _from_series(*_read_csv(args.csv), args.tacho_guess)
        elif args.bag is not None:
            result = _from_series(*_read_bag(args.bag), args.tacho_guess)
        else:
            result = identify_from_reported().as_dict()
    except ValueError as exc:
        print(f"identify: {exc}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    if args.out is not None:
        try:
            args.out.write_text(yaml.safe_dump({"plant": result}, sort_keys=False))
        except OSError as exc:
            print(f"identify: cannot write {args.out}: {exc.strerror}", file=sys.stderr)
            return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
