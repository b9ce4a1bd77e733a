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

"""Estimators of x2 = d(omega)/dt from the measured speed (erratum 7: the rig measures speed only).

Every law needs the speed derivative; it is part of the controller, chosen by name:

* ``filtered``: a first-order filtered derivative N s / (s + N), discretized exactly for a
  piecewise-linear input (the backward difference through the exact low-pass),
* ``levant``: Levant's robust exact differentiator (Levant 2003, cited by the thesis), first
  order, with Lipschitz constant L of the derivative, integrated with explicit Euler at the
  control rate (its usual sampled form).

Both compute through `self.ops` (servo_fts.core.ops), so the batch simulator runs these very
classes on arrays of runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from servo_fts.core.ops import SCALAR, Ops
from servo_fts.core.params import spec, validate_dataclass

DIFFERENTIATORS = ("filtered", "levant")


@dataclass(frozen=True)
class DifferentiatorParams:
    kind: str = "filtered"
    bandwidth: float = field(
        default=150.0, metadata=spec("rad/s", 1.0, 1e5, "filtered: corner N of N s/(s+N)")
    )
    lipschitz: float = field(
        default=2e5, metadata=spec("rpm/s^2", 1.0, 1e9, "levant: bound L on |d^2 omega/dt^2|")
    )

    def __post_init__(self) -> None:
        validate_dataclass(self, prefix="differentiator.")
        if self.kind not in DIFFERENTIATORS:
            raise ValueError(f"differentiator.kind: unknown {self.kind!r}, expected one of {DIFFERENTIATORS}")


class FilteredDerivative:
    ops: Ops = SCALAR

    def __init__(self, bandwidth: float, dt: float):
        self._N = bandwidth
        self._a = self.ops.exp(-bandwidth * dt)
        self._dt = dt
        self._prev: float | None = None
        self.value = 0.0

    def reset(self, y: float, dy: float = 0.0) -> None:
        self._prev = y
        self.value = dy

    def update(self, y: float, dt: float | None = None) -> float:
        """Return the estimate after sample `y`, taken `dt` s (default: the nominal period) after the last."""
        a = self._a
        if dt is None:
            dt = self._dt
        elif dt != self._dt:
            a = math.exp(-self._N * dt)
        if self._prev is None:
            self._prev = y
        raw = (y - self._prev) / dt
        self._prev = y
        self.value = a * self.value + (1.0 - a) * raw
        return self.value


class LevantDifferentiator:
    """z0' = -1.5 sqrt(L) |z0-y|^0.5 sign(z0-y) + z1,  z1' = -1.1 L sign(z0-y) (Levant 2003)."""

    ops: Ops = SCALAR

    def __init__(self, lipschitz: float, dt: float):
        self._L = lipschitz
        self._sqrtL = self.ops.sqrt(lipschitz)
        self._dt = dt
        self._z0: float | None = None
        self.value = 0.0

    def reset(self, y: float, dy: float = 0.0) -> None:
        self._z0 = y
        self.value = dy

    def update(self, y: float, dt: float | None = None) -> float:
        """Return the estimate after sample `y`, taken `dt` s (default: the nominal period) after the last."""
        if dt is None:
            dt = self._dt
        if self._z0 is None:
            self._z0 = y
        ops = self.ops
        err = self._z0 - y
        sgn = ops.sign(err)
        dz0 = -1.5 * self._sqrtL * ops.sqrt(ops.abs(err)) * sgn + self.value
        # Rebound, not updated in place: in a batch _z0 starts as the caller's measurement array.
        self.value = self.value + -1.1 * self._L * sgn * dt
        self._z0 = self._z0 + dz0 * dt
        return self.value


def make_differentiator(params: DifferentiatorParams, dt: float) -> FilteredDerivative | LevantDifferentiator:
    if params.kind == "levant":
        return LevantDifferentiator(params.lipschitz, dt)
    return FilteredDerivative(params.bandwidth, dt)
