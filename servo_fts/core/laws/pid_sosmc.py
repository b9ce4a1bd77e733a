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

"""PID-surface second-order SMC, thesis §3.3.

    sigma       = kp int(e) + ki int(int(e)) + kd e            (3.26, time domain)
    sigma_dot   = kp e + ki int(e) + kd e_dot
    sigma_ddot  = kp e_dot + ki e + kd e_ddot                   (3.28)
    u_eq = -1/(kd g) [kp e_dot + ki e + kd f(x) - kd r_ddot]    (3.32)
    u_sw = -(beta/g) sign(sigma_dot)                            (3.38)
    u    = u_eq + u_sw                                          (3.31)

Erratum 2: d(x,t) is dropped from the equivalent control (beta covers it). Units: e in rpm,
sigma in rpm s, sigma_dot in rpm, beta in rpm/s^2; kp in 1/s, ki in 1/s^2, kd dimensionless
(only their ratios shape the surface). Lyapunov function V = sigma_dot^2 / (2 kd) (3.33).
Anti-windup (`antiwindup`): none (default, as printed) or conditional integration of int(e)
while u = u_eq + u_sw is beyond the output limit; the sign law has no du/d(int e) to
back-calculate with, so back-calculation is not offered.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from servo_fts.core.laws.antiwindup import antiwindup_field, check_antiwindup, integrand
from servo_fts.core.laws.base import ControlLaw, LawOutput
from servo_fts.core.params import spec, validate_dataclass


@dataclass(frozen=True)
class PIDSOSMCGains:
    kp: float = field(default=1.5, metadata=spec("1/s", 0.0, 1e6, "surface proportional gain k_p (eq. 3.24)"))
    ki: float = field(default=0.0012, metadata=spec("1/s^2", 0.0, 1e8, "surface integral gain k_i (eq. 3.24)"))
    kd: float = field(default=0.02, metadata=spec("1", 1e-6, 1e4, "surface derivative gain k_d (eq. 3.24)"))
    beta: float = field(default=1.2e6, metadata=spec("rpm/s^2", 0.0, 1e10, "switching gain beta (eq. 3.38)"))
    antiwindup: str = antiwindup_field("none")

    def __post_init__(self) -> None:
        validate_dataclass(self)
        check_antiwindup(self.antiwindup, ("none", "conditional"))


class PIDSOSMC(ControlLaw):
    name = "pid_sosmc"

    def __init__(self, model, gains: PIDSOSMCGains | None = None, u_limit: float = 2.5):
        self.gains = gains if gains is not None else PIDSOSMCGains()
        super().__init__(model, u_limit)

    def reset(self) -> None:
        self.int_e = 0.0
        self.int2_e = 0.0

    def step(self, x1: float, x2: float, r: float, dt: float) -> LawOutput:
        kp, ki, kd = self.gains.kp, self.gains.ki, self.gains.kd
        g = self.model.g
        e = x1 - r
        e_dot = x2
        sigma_dot = kp * e + ki * self.int_e + kd * e_dot
        sigma = kp * self.int_e + ki * self.int2_e + kd * e
        u_eq = -(kp * e_dot + ki * e + kd * self.model.f(x1, x2)) / (kd * g)
        u_sw = -self.gains.beta / g * self.ops.sign(sigma_dot)
        self.int2_e = self.int2_e + self.int_e * dt
        # Integrating e raises sigma_dot by ki e, which lowers u: its push on u is -e.
        self.int_e = self.int_e + integrand(self.gains.antiwindup, e, -e, u_eq + u_sw, self.u_limit,
                                            ops=self.ops) * dt
        return LawOutput(u_eq + u_sw, sigma, sigma_dot, u_eq, u_sw, float("nan"))
