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

"""Anti-windup as a named strategy, shared by the laws that integrate an error or a switching term.

Like control_toolbox's AntiWindupStrategy, a law's gains carry `antiwindup`, one of

* ``none``: the integrator integrates whatever the output does;
* ``conditional`` (conditional integration, "clamping"): while the output is at its limit and
  integrating would push it further into the limit, the integrator holds;
* ``back_calculation``: the integrator is driven back by the amount the output exceeds its limit,
  state' = rate + (u_sat - u) / (T_t du/dstate), so that the output leaves the limit within the
  tracking time T_t (`tracking_time`, s) once the error reverses.

`integrand` returns the state derivative after the strategy; the law integrates it over dt. It is
written against `ops`, so it serves one loop and a batch alike.
"""

from __future__ import annotations

from dataclasses import field
from typing import Any

from servo_fts.core.ops import SCALAR, Ops
from servo_fts.core.params import spec

ANTIWINDUP: tuple[str, ...] = ("none", "conditional", "back_calculation")


def antiwindup_field(default: str) -> Any:
    """Return the `antiwindup` gain field (a validated string; see `check_antiwindup`)."""
    return field(default=default, metadata={"choices": ANTIWINDUP,
                                            "description": "anti-windup strategy: " + ", ".join(ANTIWINDUP)})


def tracking_time_field(default: float = 0.05) -> Any:
    return field(default=default, metadata=spec("s", 1e-4, 100.0, "back-calculation tracking time T_t"))


def check_antiwindup(value: Any, allowed: tuple[str, ...] = ANTIWINDUP) -> None:
    if not isinstance(value, str) or value not in allowed:
        raise ValueError(f"antiwindup: unknown strategy {value!r}, expected one of {allowed}")


def integrand(strategy: str, rate: Any, push: Any, u: Any, limit: Any, back_gain: Any = 0.0,
              ops: Ops = SCALAR) -> Any:
    """d(state)/dt of an integrator under `strategy` (the same for every run of a batch).

    rate: the derivative without anti-windup; push: its effect on u in sign (> 0: integrating
    raises u); u: the output before the limit; limit: the output limit (V);
    back_gain: 1 / (T_t du/dstate), for back-calculation.
    """
    if strategy == "none":
        return rate
    if strategy == "conditional":
        frozen = ((u >= limit) & (push > 0.0)) | ((u <= -limit) & (push < 0.0))
        return ops.where(frozen, 0.0, rate)
    return rate + back_gain * (ops.clip(u, -limit, limit) - u)
