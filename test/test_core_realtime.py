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

"""The real-time loop in the core: late samples, the oscillation of issue 8, the supervisor, the gain check."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from servo_fts.backends import SimBackend
from servo_fts.core.controller import ControllerConfig, SpeedController
from servo_fts.core.faults import FaultState
from servo_fts.core.gainsets import load_gain_set
from servo_fts.core.laws import LAW_NAMES
from servo_fts.core.plant import RPM_PER_RAD_S, PMSParams, PMSPlant, SpeedSensor, discretize
from servo_fts.core.supervisor import (
    LossOfControlDetector,
    Mode,
    SupervisedController,
    SupervisorParams,
    check_gains,
)

RETUNED = load_gain_set("retuned")


def late_loop(law: str, measured_dt: bool, seconds: float = 12.0, r: float = 1200.0, seed: int = 1):
    """Return a loaded real-time loop: periods of 1.2-2 ms (500-830 Hz) and, now and then, a 10-90 ms stall.

    The sim backend advances the motor by the time that really passed (as a motor does); the
    controller is told that interval (measured_dt) or assumes its nominal 1 ms.
    """
    rng = np.random.default_rng(seed)
    be = SimBackend(dt=1e-3, seed=0)
    ctrl = SpeedController(ControllerConfig(law, 2.5, 1e-3), RETUNED[law])
    u, t, speeds = 0.0, 0.0, []
    while t < seconds:
        dt = rng.uniform(1.2e-3, 2.0e-3)
        if rng.random() < 0.002:
            dt = rng.uniform(0.01, 0.09)
        sample = be.step(u, dt)
        t += dt
        u = ctrl.step(sample.velocity * RPM_PER_RAD_S, r, dt if measured_dt else None).u
        speeds.append(be.plant.speed_rpm)
    return np.array(speeds)


def test_the_issue8_oscillation_is_a_wrong_sample_interval():
    # The mechanism: assuming 1 ms while 1.2-2 ms pass over-estimates x2 by that ratio, and the
    # equivalent control feeds x2 back with a loop gain of (a1 - lam)/a1 ~ 0.98: above one, the
    # loop falls into the full-range oscillation seen on the loaded machine (-2400..+2400 rpm).
    w = late_loop("smc_sign", measured_dt=False)
    assert w.min() < -1500.0 and w.max() > 2000.0


@pytest.mark.parametrize("law", LAW_NAMES)
def test_every_law_holds_a_late_loop_with_the_measured_interval(law):
    w = late_loop(law, measured_dt=True)
    tail = w[len(w) // 4:]
    assert w.min() > -5.0, "reversal"
    assert np.all(np.abs(tail - 1200.0) < 200.0), (tail.min(), tail.max())
    assert np.median(np.abs(tail - 1200.0)) < 20.0


def test_plant_variable_step_is_the_exact_zoh_and_time_does_not_drift():
    p = PMSParams()
    a, b = PMSPlant(p, 1e-3), PMSPlant(p, 1e-3)
    a.step(2.0, 1.6e-3)
    Ad, Bd = discretize(p, FaultState(), 1.6e-3)
    z = Ad @ np.zeros(2) + Bd @ np.array([2.0, 0.0])
    assert a.omega == pytest.approx(z[0], rel=1e-12) and a.current == pytest.approx(z[1], rel=1e-12)
    for _ in range(1000):
        b.step(1.0, 1.2345e-3)
    assert b.t == pytest.approx(1.2345, abs=1e-9)
    # The nominal step is untouched (lock-step exactness).
    c, d = PMSPlant(p, 1e-3), PMSPlant(p, 1e-3)
    c.step(1.0)
    d.step(1.0, 1e-3)
    assert (c.omega, c.current) == (d.omega, d.current)


def test_a_gap_is_not_differenced():
    ctrl = SpeedController(ControllerConfig("pi", 2.5, 1e-3), RETUNED["pi"])
    for _ in range(50):
        ctrl.step(1000.0, 1200.0, 1e-3)
    out = ctrl.step(1100.0, 1200.0, 0.5)  # 100 rpm after half a second: no 1e5 rpm/s acceleration
    assert abs(out.x2) < 1.0 and ctrl.gaps == 1


def supervised_run(law: str, r: float, eta: float, gains=None, fallback: str | None = "pi", seconds: float = 3.0):
    p = PMSParams()
    plant, sensor = PMSPlant(p, 1e-3), SpeedSensor(None, 1e-3, 0)
    sc = SupervisedController(SpeedController(ControllerConfig(law, 2.5, 1e-3), gains or RETUNED[law], p),
                              fallback, RETUNED["pi"])
    speeds = []
    for k in range(round(seconds / 1e-3)):
        t = k * 1e-3
        if k == 1000:
            plant.faults = FaultState(eta=eta)
        out = sc.step(t, sensor.measure(plant.speed_rpm, plant.faults), r)
        plant.step(out.u)
        speeds.append(plant.speed_rpm)
    return sc, np.array(speeds)


@pytest.mark.parametrize("law", LAW_NAMES)
@pytest.mark.parametrize(("r", "eta"), [(1200.0, 1.0), (1800.0, 1.0), (-1200.0, 0.5), (500.0, 0.0)])
def test_the_supervisor_leaves_healthy_runs_alone(law, r, eta):
    sc, _ = supervised_run(law, r, eta)
    assert sc.mode == Mode.PRIMARY, sc.supervisor.events


def test_an_unstable_law_is_caught_and_the_fallback_recovers():
    sc, w = supervised_run("adftsmc2", 1500.0, 0.0, gains=replace(RETUNED["adftsmc2"], p1=0.0))
    assert sc.mode == Mode.FALLBACK and sc.ctrl.name == "pi"
    t_caught, _, reason = sc.supervisor.events[0]
    assert t_caught < 0.5 and "wrong-way" in reason
    assert w.max() < 2300.0  # caught before the runaway reached full speed (2755 rpm)
    assert np.all(np.abs(w[-500:] - 1500.0) < 15.0)


def test_without_a_fallback_the_output_goes_to_zero_and_stays():
    sc, w = supervised_run("adftsmc2", 1500.0, 0.0, gains=replace(RETUNED["adftsmc2"], p1=0.0), fallback=None)
    assert sc.mode == Mode.STOPPED
    assert sc.ctrl.u_last == 0.0 and abs(w[-1]) < 50.0
    sc.rearm()
    assert sc.mode == Mode.PRIMARY


def test_detector_reversal_and_held_saturation():
    det = LossOfControlDetector(SupervisorParams())
    verdicts = [det.update(k * 1e-3, -50.0 - k, 1200.0, 1.0, 0.0, 2.5) for k in range(100)]
    assert any(v.lost and "reversal" in v.reason for v in verdicts)
    det = LossOfControlDetector(SupervisorParams(saturation_s=0.5))
    verdicts = [det.update(k * 1e-3, 2700.0, 3000.0, 2.5, 1.0, 2.5) for k in range(600)]
    assert verdicts[-1].lost and "saturated" in verdicts[-1].reason
    bang = LossOfControlDetector(SupervisorParams(saturation_s=0.5))
    assert not any(bang.update(k * 1e-3, 1200.0, 1200.0, 2.5 * (-1) ** k, 0.0, 2.5).lost for k in range(2000))


@pytest.mark.parametrize("law", LAW_NAMES)
def test_the_shipped_gains_pass_the_gain_check(law):
    assert check_gains(law, RETUNED[law], PMSParams(), 1000.0, 2.5) == ""


@pytest.mark.parametrize(("law", "change", "words"), [
    ("adftsmc2", {"p1": 0.0}, "wrong-way"),
    ("sta", None, "bang-bang"),  # the printed STA gains at 1 kHz
])
def test_gains_that_would_hurt_are_refused(law, change, words):
    gains = load_gain_set("thesis")[law] if change is None else replace(RETUNED[law], **change)
    reason = check_gains(law, gains, PMSParams(), 1000.0, 2.5)
    assert words in reason and "\n" not in reason


def test_loop_timing_counts_late_and_missed_periods_and_grades_the_rate():
    from servo_fts.core.timing import ERROR, OK, WARN, AgeStats, LoopTiming, TimingParams

    lt = LoopTiming(TimingParams(rate_hz=1000.0, overrun_s=0.5))
    t = 0.0
    for _ in range(1000):
        lt.tick(t)
        t += 1e-3
    lt.tick(t + 0.0045)  # one period of 5.5 ms: late, 4 periods missed
    t += 0.0045
    w = lt.window(t)
    assert w.late == 1 and w.missed == 4 and w.rate_hz == pytest.approx(1000.0, rel=0.01)
    assert lt.health(t)[0] == OK
    for _ in range(700):  # 700 Hz: WARN
        t += 1 / 700
        lt.tick(t)
    lt.window(t)
    assert lt.health(t)[0] == WARN
    for _ in range(3):  # 200 Hz for 1.5 s: cannot keep up
        for _ in range(100):
            t += 5e-3
            lt.tick(t)
        lt.window(t)
    level, message = lt.health(t)
    assert level == ERROR and "cannot keep up" in message
    ages = AgeStats(limit_s=0.05)
    for a in (0.001, 0.002, 0.003, 0.2):
        ages.add(a)
    s = ages.window()
    assert s["age_ms_max"] == pytest.approx(200.0) and s["age_over_limit"] == 1
