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

"""The driver's hardware abstraction: what a `backend` of the `driver` node must do.

A backend owns the motor side of one control period. The driver calls `read()` once at start,
then `step(u, dt)` once per period: apply `u` volts for one period (or for `dt` s, the time that
really passed since the last step, in real time) and return the measurement at its end. A real
rig ignores `dt`: its motor turns on its own clock. `sim` runs the core's plant model; `serial`
talks to a DAQ bridge (`SerialBackend` in servo_fts.hw.serial_backend). This module holds the
protocol and the sim backend.
Everything here is plain Python (no rclpy), so backends are tested without ROS.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from servo_fts.core.faults import FaultState
from servo_fts.core.plant import RPM_PER_RAD_S, PMSParams, PMSPlant, SensorParams, SpeedSensor


@dataclass(frozen=True)
class Sample:
    t: float  # s, backend time of the measurement
    position: float  # rad, shaft angle (nan when the rig has no encoder reading)
    velocity: float  # rad/s, measured speed after the measurement filter
    applied_voltage: float  # V, what actually reached the amplifier input
    ok: bool = True  # False when the link/measurement is not trustworthy


class Backend(Protocol):
    dt: float

    def read(self) -> Sample: ...

    def step(self, u: float, dt: float | None = None) -> Sample: ...

    def set_faults(self, faults: FaultState) -> None: ...

    def close(self) -> None: ...


class SimBackend:
    """The PMS model as a backend: exact plant step, seeded tacho noise, the 250 rad/s filter."""

    def __init__(self, params: PMSParams | None = None, sensor: SensorParams | None = None,
                 dt: float = 1e-3, seed: int = 0, faults: FaultState | None = None):
        self.dt = dt
        self.plant = PMSPlant(params, dt, faults)
        self.sensor = SpeedSensor(sensor, dt, seed)
        self._last = self._measure()

    def _measure(self) -> Sample:
        y_rpm = self.sensor.measure(self.plant.speed_rpm, self.plant.faults)
        return Sample(self.plant.t, self.plant.theta, y_rpm / RPM_PER_RAD_S, self.plant.u_applied)

    def read(self) -> Sample:
        return self._last

    def step(self, u: float, dt: float | None = None) -> Sample:
        """Hold `u` for one nominal period, or for `dt` s: the time that really passed in real time."""
        self.plant.step(u, dt)
        y_rpm = self.sensor.measure(self.plant.speed_rpm, self.plant.faults, dt)
        self._last = Sample(self.plant.t, self.plant.theta, y_rpm / RPM_PER_RAD_S, self.plant.u_applied)
        return self._last

    def set_faults(self, faults: FaultState) -> None:
        self.plant.faults = faults

    def close(self) -> None:
        pass
