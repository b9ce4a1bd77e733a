# Copyright 2026 servo_fts developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""The fault decision of `eta_monitor`: evidence rules, thresholds, confirmation, hysteresis, staleness.

Pure logic (no ROS, no clock of its own): the caller feeds evidence with two times,

* ``t``   the sample time of the evidence (the joint_states stamp: sim time in lock-step, the
          driver's clock in real time), on which confirmation and hysteresis are timed, and
* ``now`` a steady clock of the caller's (time.monotonic), on which staleness is judged: a
          stalled /clock or a dead driver stops ``t`` but never ``now``.

Evidence (what a controller reset or a watchdog trip cannot fake):
* the monitor's own RLS estimate (servo_fts.core.rls), computed from what reached the motor and
  what the tacho measured, whatever the controller believes;
* the controller's eta_hat only while the controller says it is valid (controller_signals'
  eta_valid = 1: law with an estimator running normally, not just reset, tripped or in a
  fallback). An invalid or absent flag means the controller's estimate is not evidence at all.
`evidence` chooses how the two combine: "rls" (own estimate only), "controller" (valid eta_hat
only), "max" (either; the larger), "agree" (the smaller of the two when both are there, else the
one there is; a fault needs both to see it once both exist).

Decision: the evidence must stay at or above `warn_eta` for `confirm_time` (sample time) to
raise `detected`; it clears after `confirm_time` below `warn_eta * clear_ratio` (hysteresis).
Nothing is decided in the first `arm_time` after the first sample (estimators converge) or after
a gap in the samples longer than `stale_after` (the confirmation timers restart).

Level (ints equal to diagnostic_msgs/DiagnosticStatus levels): STALE when no new sample (a stamp
later than the last) arrived for `stale_after` of the steady clock, or none ever did; else ERROR
when detected and the evidence is at or above `error_eta`; WARN when detected, or when the two
estimates have disagreed by more than `disagree_eta` for `disagree_time` (what a sensor fault
causes: the RLS sees a wrong gain, the model-based estimate does not); else OK.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

OK, WARN, ERROR, STALE = 0, 1, 2, 3
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}
EVIDENCE = ("max", "rls", "controller", "agree")


@dataclass(frozen=True)
class DetectorConfig:
    """Every threshold and time of the decision; units and ranges in `SPECS`."""

    warn_eta: float = 0.15  # chosen from the statistics in docs/detection.md
    error_eta: float = 0.6
    clear_ratio: float = 0.5
    confirm_time: float = 0.2
    disagree_eta: float = 0.3
    disagree_time: float = 1.0
    stale_after: float = 0.5
    arm_time: float = 1.0
    evidence: str = "agree"

    def __post_init__(self) -> None:
        for f in fields(self):
            if f.name == "evidence":
                continue
            v = getattr(self, f.name)
            unit, low, high, _ = SPECS[f.name]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or not low <= v <= high:
                raise ValueError(f"{f.name}: must be a number in [{low:g}, {high:g}] {unit}, got {v!r}")
        if self.error_eta < self.warn_eta:
            raise ValueError(f"error_eta: {self.error_eta:g} must be >= warn_eta {self.warn_eta:g}")
        if self.evidence not in EVIDENCE:
            raise ValueError(f"evidence: unknown rule {self.evidence!r}, expected one of {EVIDENCE}")


# name -> (unit, low, high, meaning); the node's parameter descriptors are built from these.
SPECS: dict[str, tuple[str, float, float, str]] = {
    "warn_eta": ("1", 0.01, 2.0, "evidence at or above which a fault is detected (after confirm_time)"),
    "error_eta": ("1", 0.01, 2.0, "evidence at or above which a detected fault is ERROR"),
    "clear_ratio": ("1", 0.05, 1.0, "a fault clears below warn_eta x clear_ratio (hysteresis)"),
    "confirm_time": ("s", 0.0, 60.0, "evidence must stay beyond a threshold this long (sample time)"),
    "disagree_eta": ("1", 0.01, 2.0, "RLS and valid controller estimates disagree beyond this"),
    "disagree_time": ("s", 0.0, 600.0, "a disagreement must persist this long (sample time)"),
    "stale_after": ("s", 0.01, 60.0, "no new sample for this long (steady clock) -> STALE"),
    "arm_time": ("s", 0.0, 600.0, "no decision this long after the first sample or a gap (sample time)"),
}


def combine(rule: str, eta_rls: float, eta_ctrl: float, ctrl_valid: bool) -> float:
    """Return the evidence of one instant under `rule` (NaN: no evidence)."""
    rls = eta_rls if math.isfinite(eta_rls) else math.nan
    ctrl = eta_ctrl if ctrl_valid and math.isfinite(eta_ctrl) else math.nan
    if rule == "rls":
        return rls
    if rule == "controller":
        return ctrl
    have = [e for e in (rls, ctrl) if math.isfinite(e)]
    if not have:
        return math.nan
    return max(have) if rule == "max" else min(have)


class FaultDetector:
    """Feed `update(t, now, eta_rls, eta_ctrl, ctrl_valid)` per sample (or per batch of samples);
    read `detected`, `level(now)`, `message(now)`.
    """

    def __init__(self, config: DetectorConfig | None = None):
        self.config = config or DetectorConfig()
        self.reset()

    def reset(self) -> None:
        self.detected = False
        self.detections = 0  # rising edges of `detected`
        self.detected_at = math.nan  # sample time of the last detection
        self.latency = math.nan  # detected_at - onset (onset: evidence last below the clear level)
        self.onset = math.nan
        self.evidence = math.nan
        self.eta_rls = math.nan
        self.eta_ctrl = math.nan
        self.ctrl_valid = False
        self.disagree = False
        self.t = math.nan  # sample time of the newest sample
        self.last_arrival = math.nan  # steady time at which it arrived
        self.samples = 0
        self.gaps = 0  # sample-time gaps longer than stale_after (decision re-armed)
        self._armed_at = math.nan
        self._above_since = math.nan
        self._below_since = math.nan
        self._disagree_since = math.nan

    # -- feeding ------------------------------------------------------------------------------
    def update(self, t: float, now: float, eta_rls: float, eta_ctrl: float = math.nan,
               ctrl_valid: bool = False) -> bool:
        """One sample's evidence at sample time `t`, arriving at steady time `now`. Returns `detected`.

        A sample whose `t` is not later than the last one (a re-published lock-step sample, an
        out-of-order one) changes nothing: it is not news, so it does not keep the input fresh either.
        """
        c = self.config
        if not math.isfinite(t) or (math.isfinite(self.t) and t <= self.t):
            return self.detected
        if math.isnan(self.t) or t - self.t > c.stale_after:
            if math.isfinite(self.t):
                self.gaps += 1
            self._armed_at = t + c.arm_time
            self._above_since = self._below_since = self._disagree_since = math.nan
        self.t, self.last_arrival = t, now
        self.samples += 1
        self.eta_rls, self.eta_ctrl, self.ctrl_valid = eta_rls, eta_ctrl, bool(ctrl_valid)
        e = combine(c.evidence, eta_rls, eta_ctrl, ctrl_valid)
        self.evidence = e
        self._track_disagreement(t)
        if not math.isfinite(e):
            # No evidence now: neither confirm nor clear on it.
            self._above_since = self._below_since = math.nan
            return self.detected
        clear_level = c.warn_eta * c.clear_ratio
        if e >= c.warn_eta:
            if math.isnan(self._above_since):
                self._above_since = t
            self._below_since = math.nan
        else:
            self._above_since = math.nan
            if e < clear_level:
                self.onset = t
                if math.isnan(self._below_since):
                    self._below_since = t
            else:
                self._below_since = math.nan
        if t < self._armed_at:
            return self.detected
        if not self.detected and math.isfinite(self._above_since) and t - self._above_since >= c.confirm_time:
            self.detected = True
            self.detections += 1
            self.detected_at = t
            onset = self.onset if math.isfinite(self.onset) else self._above_since
            self.latency = t - onset
        elif self.detected and math.isfinite(self._below_since) and t - self._below_since >= c.confirm_time:
            self.detected = False
        return self.detected

    def _track_disagreement(self, t: float) -> None:
        c = self.config
        both = math.isfinite(self.eta_rls) and self.ctrl_valid and math.isfinite(self.eta_ctrl)
        if both and abs(self.eta_rls - self.eta_ctrl) > c.disagree_eta:
            if math.isnan(self._disagree_since):
                self._disagree_since = t
            if t - self._disagree_since >= c.disagree_time:
                self.disagree = True
        else:
            self._disagree_since = math.nan
            self.disagree = False

    # -- reading ------------------------------------------------------------------------------
    def stale(self, now: float) -> bool:
        """No new sample for longer than stale_after (steady clock), or never one."""
        return math.isnan(self.last_arrival) or now - self.last_arrival > self.config.stale_after

    def level(self, now: float) -> int:
        if self.stale(now):
            return STALE
        if self.detected:
            e = self.evidence
            return ERROR if math.isfinite(e) and e >= self.config.error_eta else WARN
        return WARN if self.disagree else OK

    def message(self, now: float) -> str:
        c = self.config
        if math.isnan(self.last_arrival):
            return "stale: no measurement received yet"
        if self.stale(now):
            return f"stale: no new measurement for {now - self.last_arrival:.2f} s (> {c.stale_after:g} s)"
        e = self.evidence
        if self.detected:
            limit = c.error_eta if math.isfinite(e) and e >= c.error_eta else c.warn_eta
            text = (f"component fault: eta {e:.2f} >= {limit:g}" if math.isfinite(e)
                    else "component fault (no evidence now)")
        elif not math.isfinite(e):
            text = "no evidence yet (motor unexcited, estimator converging or controller estimate not valid)"
        else:
            text = "no fault"
        if self.disagree:
            text = "estimates disagree" if not self.detected else text + "; estimates disagree"
        return text
