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

"""An independent estimate of the component fault eta from applied voltage and measured speed alone.

Recursive least squares with exponential forgetting on the discretized first-order speed model

    y[n+1] = a y[n] + b u_mean[n]          (n counts windows of `decimation` samples)

where y is the measured speed (rpm, scaled to krpm inside) at the window edges and u_mean is the
voltage that actually reached the amplifier (the driver's `applied_voltage`, i.e. after
saturation, actuator fault and dead-zone) averaged over the window. The window (default 20 ms)
is long against the electrical (L/R = 1 ms) and measurement-filter (4 ms) lags, short against the
mechanical time constant (~0.27 s), so the slow pole dominates.

The identified model is mapped to eta through the core's PMS parameters: the magnet adds
eta d_magnet of viscous damping (`PMSParams.damping`), and the steady-state gain is
`PMSParams.dc_gain_rpm_per_volt(eta)` = K_amp K_t T_rpm / (d(eta) R + K_t K_b), so

    G = b / (1 - a) (rpm/V)  ->  d = (K_amp K_t T_rpm / G - K_t K_b) / R  ->  eta = (d - d_m - d_k) / d_magnet.

The gain is used (not the pole) because it stays identifiable when the loop sits at a constant
set point (y proportional to u: only the ratio b/(1-a) is excited); the pole estimate
`eta_pole` is reported too and is meaningful only after transients. The covariance trace is
capped so that forgetting without excitation cannot blow it up. No ROS here.
"""

from __future__ import annotations

import math

import numpy as np

from servo_fts.core.plant import PMSParams

_Y_SCALE = 1e-3  # rpm -> krpm: keeps a and b of similar size


def eta_from_dc_gain(p: PMSParams, gain_rpm_per_volt: float) -> float:
    """Invert `PMSParams.dc_gain_rpm_per_volt`: the eta that gives this steady-state gain."""
    if not (math.isfinite(gain_rpm_per_volt) and gain_rpm_per_volt > 0.0) or p.d_magnet <= 0.0:
        return math.nan
    return (p.damping_for_dc_gain(gain_rpm_per_volt) - p.d_m - p.d_k) / p.d_magnet


def eta_from_pole(p: PMSParams, a: float, window_s: float) -> float:
    """Eta from the discrete slow pole a = exp(-window/tau), tau ~ J R / (d R + K_t K_b)."""
    if not (0.0 < a < 1.0) or p.d_magnet <= 0.0:
        return math.nan
    inv_tau = -math.log(a) / window_s
    d = p.J * inv_tau - p.K_t * p.K_b / p.R
    return (d - p.d_m - p.d_k) / p.d_magnet


class RlsEtaEstimator:
    """Feed one (measured speed, applied voltage) pair per sample; read `eta`.

    `update(y_rpm, u_applied)` takes the speed measured at the end of a sample and the voltage
    applied during that sample. `eta` is NaN until `min_windows` windows with enough excitation
    (|u_mean| >= min_excitation_v) have been seen.
    """

    def __init__(self, params: PMSParams | None = None, dt: float = 1e-3, decimation: int = 20,
                 forgetting: float = 0.98, min_excitation_v: float = 0.2, p0: float = 100.0,
                 max_trace: float = 1e3, min_windows: int = 10):
        if not (0.0 < forgetting <= 1.0):
            raise ValueError(f"forgetting: must be in (0, 1], got {forgetting!r}")
        if decimation < 1:
            raise ValueError(f"decimation: must be >= 1 sample, got {decimation!r}")
        if not (dt > 0.0 and math.isfinite(dt)):
            raise ValueError(f"dt: must be a positive period in s, got {dt!r}")
        self.params = params or PMSParams()
        self.dt = dt
        self.decimation = int(decimation)
        self.forgetting = forgetting
        self.min_excitation_v = min_excitation_v
        self.p0 = p0
        self.max_trace = max_trace
        self.min_windows = min_windows
        self.reset()

    @property
    def window_s(self) -> float:
        return self.decimation * self.dt

    def reset(self) -> None:
        g0 = self.params.dc_gain_rpm_per_volt(0.0) * _Y_SCALE
        a0 = math.exp(-self.window_s / 0.27)
        self.theta = np.array([a0, g0 * (1.0 - a0)])  # start at the healthy model
        self.P = np.eye(2) * self.p0
        self._y_start: float | None = None
        self._u_sum = 0.0
        self._n = 0
        self.windows = 0
        self.eta = math.nan
        self.eta_pole = math.nan

    def update(self, y_rpm: float, u_applied: float) -> float:
        if not (math.isfinite(y_rpm) and math.isfinite(u_applied)):
            # A gap breaks the window: start a new one at the next good sample.
            self._y_start, self._u_sum, self._n = None, 0.0, 0
            return self.eta
        y = y_rpm * _Y_SCALE
        if self._y_start is None:
            self._y_start = y
            return self.eta
        self._u_sum += u_applied
        self._n += 1
        if self._n < self.decimation:
            return self.eta
        u_mean = self._u_sum / self._n
        phi = np.array([self._y_start, u_mean])
        self._y_start, self._u_sum, self._n = y, 0.0, 0
        if abs(u_mean) < self.min_excitation_v:
            return self.eta  # motor (nearly) unpowered: nothing to learn about the gain
        P = self.P
        Pphi = P @ phi
        k = Pphi / (self.forgetting + phi @ Pphi)
        self.theta = self.theta + k * (y - phi @ self.theta)
        P = (P - np.outer(k, Pphi)) / self.forgetting
        tr = float(np.trace(P))
        if tr > self.max_trace:
            P *= self.max_trace / tr
        self.P = 0.5 * (P + P.T)
        self.windows += 1
        a, b = float(self.theta[0]), float(self.theta[1])
        if self.windows >= self.min_windows and 0.0 < a < 1.0:
            self.eta = eta_from_dc_gain(self.params, b / (1.0 - a) / _Y_SCALE)
            self.eta_pole = eta_from_pole(self.params, a, self.window_s)
        return self.eta

    @property
    def dc_gain_rpm_per_volt(self) -> float:
        a, b = float(self.theta[0]), float(self.theta[1])
        return b / (1.0 - a) / _Y_SCALE if a < 1.0 else math.nan
