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

"""The results the thesis reports (§5.1.1-5.2.6, ch. 6), read off its plots and text.

Each row: section, set point (rpm), eta, law, steady-state control band (V), settling time (s),
steady-state error (rpm), and notes. `None` where the thesis gives nothing. For §5.2 the thesis
gives ADFTSMC-2's settling time only relative to ADFTSMC-1 ("0.19 s faster"): `settle_faster_s`.
Erratum 8: §5.1.3 at 1800 rpm swaps its two bands; both are recorded as printed, flagged.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Reported:
    section: str
    setpoint: float
    eta: float
    law: str
    band: tuple[float, float] | None
    settling_time: float | None = None
    sse_rpm: float | None = None
    speed_ss: float | None = None  # where the thesis says the speed "remains at" a value
    overshoot_pct: float | None = None
    settle_faster_s: float | None = None  # ADFTSMC-2 vs ADFTSMC-1
    note: str = ""


REPORTED: tuple[Reported, ...] = (
    Reported("5.1.1", 1200, 0.0, "smc_sign", (0.8, 1.4), note="deviates ~50 rpm"),
    Reported("5.1.1", 1200, 0.0, "smc_sat", (1.0, 1.2), 0.24, 10.0, overshoot_pct=0.0),
    Reported("5.1.1", 1800, 0.0, "smc_sign", (1.0, 2.25), note="deviates ~65 rpm"),
    Reported("5.1.1", 1800, 0.0, "smc_sat", (1.6, 1.7), 0.22, 5.0, overshoot_pct=0.0),
    Reported("5.1.2", 1200, 0.0, "sta", (1.0, 1.15), 0.22, 10.0),
    Reported("5.1.2", 1800, 0.0, "sta", (1.6, 1.65), 0.21, 14.0, overshoot_pct=0.0),
    Reported("5.1.3", 1200, 0.0, "pid_sosmc", (1.0, 1.16), 0.19, 17.0, overshoot_pct=0.0),
    Reported("5.1.3", 1800, 0.0, "pid_sosmc", (1.0, 2.25), 0.19, 14.0, overshoot_pct=0.0,
             note="erratum 8: printed band swapped with SMC sign's (0.8-1.65)"),
    Reported("5.2.1", 1200, 0.5, "adftsmc2", (1.10, 1.15), sse_rpm=5.0, settle_faster_s=0.19, overshoot_pct=0.0),
    Reported("5.2.1", 1200, 0.5, "adftsmc1", (1.0, 1.25), sse_rpm=9.0, overshoot_pct=0.0),
    Reported("5.2.1", 1200, 0.5, "smc_sign", (0.8, 1.4), speed_ss=1100.0, note="8.3 % SSE", overshoot_pct=0.0),
    Reported("5.2.2", 1200, 0.8, "adftsmc2", (1.10, 1.15), sse_rpm=6.0, settle_faster_s=0.21, overshoot_pct=0.0),
    Reported("5.2.2", 1200, 0.8, "adftsmc1", (0.9, 1.25), sse_rpm=11.0, overshoot_pct=0.0),
    Reported("5.2.2", 1200, 0.8, "smc_sign", (0.6, 1.6), speed_ss=1050.0, note="12.5 % SSE", overshoot_pct=0.0),
    Reported("5.2.3", 1200, 1.0, "adftsmc2", (1.10, 1.15), sse_rpm=8.0, settle_faster_s=0.19, overshoot_pct=0.0),
    Reported("5.2.3", 1200, 1.0, "adftsmc1", (0.85, 1.25), sse_rpm=13.0, overshoot_pct=0.0),
    Reported("5.2.3", 1200, 1.0, "smc_sign", (0.5, 1.65), speed_ss=1000.0, note="16.6 % SSE", overshoot_pct=0.0),
    Reported("5.2.4", 1800, 0.5, "adftsmc2", (1.6, 1.65), sse_rpm=5.0, overshoot_pct=0.0, settle_faster_s=0.1),
    Reported("5.2.4", 1800, 0.5, "adftsmc1", (1.5, 1.75), sse_rpm=12.0, overshoot_pct=2.77),
    Reported("5.2.4", 1800, 0.5, "smc_sign", (1.2, 1.85), speed_ss=1700.0, note="5.55 % SSE"),
    Reported("5.2.5", 1800, 0.8, "adftsmc2", (1.6, 1.65), sse_rpm=5.0, overshoot_pct=0.0, settle_faster_s=0.1),
    Reported("5.2.5", 1800, 0.8, "adftsmc1", (1.55, 1.85), sse_rpm=11.0, overshoot_pct=2.65),
    Reported("5.2.5", 1800, 0.8, "smc_sign", (1.2, 2.1), speed_ss=1600.0, note="11.1 % SSE"),
    Reported("5.2.6", 1800, 1.0, "adftsmc2", (1.6, 1.65), sse_rpm=4.0, overshoot_pct=2.7, settle_faster_s=0.18),
    Reported("5.2.6", 1800, 1.0, "adftsmc1", (1.25, 1.85), sse_rpm=13.0, overshoot_pct=1.65),
    Reported("5.2.6", 1800, 1.0, "smc_sign", (1.0, 2.2), speed_ss=1500.0, note="16.6 % SSE"),
)

CONCLUSIONS = (
    ("chatter_vs_adftsmc1", "ADFTSMC-2 chatters ~8x less than ADFTSMC-1 at steady state (band width)"),
    ("chatter_vs_smc", "ADFTSMC-2 chatters ~23x less than traditional SMC at steady state (band width)"),
    ("smc_sse_under_load", "traditional SMC never reaches the set point under the load (~12 % SSE on average)"),
    ("adftsmc2_faster", "ADFTSMC-2 settles ~0.18 s faster than ADFTSMC-1 on average"),
)


def reported(law: str, setpoint: float, eta: float) -> Reported | None:
    for row in REPORTED:
        if row.law == law and row.setpoint == setpoint and abs(row.eta - eta) < 1e-9:
            return row
    return None
