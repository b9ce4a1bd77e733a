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

"""Plain PI speed controller: the baseline most users try first (not in the thesis).

    u = -(kp e + ki int(e)),   e = x1 - r

with anti-windup by a named strategy (`antiwindup`, servo_fts.core.laws.antiwindup; default
conditional integration: the integral stops growing while the output is at the limit and the
error would push it further; back-calculation has du/d(int e) = -ki). Handover seeds the integral so that u
continues from the last applied voltage. Units: kp in V/rpm, ki in V/(rpm s).
Reported signals: s = e, s_dot = x2, u_eq = integral part, u_sw = proportional part.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from servo_fts.core.laws.antiwindup import antiwindup_field, check_antiwindup, integrand, tracking_time_field
from servo_fts.core.laws.base import ControlLaw, LawOutput
from servo_fts.core.params import spec, validate_dataclass


@dataclass(frozen=True)
class PIGains:
    kp: float = field(default=2e-3, metadata=spec("V/rpm", 0.0, 10.0, "proportional gain"))
    ki: float = field(default=4e-2, metadata=spec("V/(rpm s)", 0.0, 1e3, "integral gain"))
    antiwindup: str = antiwindup_field("conditional")
    tracking_time: float = tracking_time_field()

    def __post_init__(self) -> None:
        validate_dataclass(self)
        check_antiwindup(self.antiwindup)


class PI(ControlLaw):
    name = "pi"

    def __init__(self, model, gains: PIGains | None = None, u_limit: float = 2.5):
        self.gains = gains if gains is not None else PIGains()
        super().__init__(model, u_limit)

    def reset(self) -> None:
        self.int_e = 0.0

    def handover(self, u_last: float, x1: float, x2: float, r: float) -> None:
        if self.gains.ki > 0.0:
            self.int_e = -(u_last + self.gains.kp * (x1 - r)) / self.gains.ki

    def step(self, x1: float, x2: float, r: float, dt: float) -> LawOutput:
        e = x1 - r
        u_p = -self.gains.kp * e
        u_i = -self.gains.ki * self.int_e
        u = u_p + u_i
        gn = self.gains
        back = self.ops.safe_div(-1.0, gn.ki * gn.tracking_time) if gn.antiwindup == "back_calculation" else 0.0
        self.int_e = self.int_e + integrand(gn.antiwindup, e, -e, u, self.u_limit, back, self.ops) * dt
        return LawOutput(u, e, x2, u_i, u_p, float("nan"))
