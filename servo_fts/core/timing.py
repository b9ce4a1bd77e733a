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

"""Loop timing as the nodes report it: achieved rate, late and missed periods, an age distribution.

Like diagnostic_updater's FrequencyStatus, with a window: `LoopTiming.tick(now)` once per loop
period (steady clock, s); `window()` summarises the periods since the last call and starts a new
window; `health()` grades it against the nominal rate:

* WARN when the achieved rate is below (1 - rate_tolerance) x nominal, or more than
  late_fraction_warn of the periods were late (longer than late_factor x nominal);
* ERROR ("cannot keep up") once the achieved rate stayed below min_rate_fraction x nominal for
  overrun_s without a break: the node then acts (0 V), it does not only report.

`AgeStats` keeps the distribution of a per-sample age (e.g. how old a measurement was when the
controller used it) over the same window.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from servo_fts.core.params import spec, validate_dataclass

OK, WARN, ERROR = 0, 1, 2


@dataclass(frozen=True)
class TimingParams:
    rate_hz: float = field(default=1000.0, metadata=spec("Hz", 1.0, 1e5, "nominal loop rate"))
    late_factor: float = field(default=1.5, metadata=spec("1", 1.01, 100.0, "late: a period above this x nominal"))
    rate_tolerance: float = field(default=0.1, metadata=spec("1", 0.0, 0.9, "WARN below (1 - this) x nominal rate"))
    late_fraction_warn: float = field(default=0.05, metadata=spec("1", 0.0, 1.0, "WARN above this fraction late"))
    min_rate_fraction: float = field(default=0.5, metadata=spec("1", 0.01, 1.0, "ERROR below this x nominal rate"))
    overrun_s: float = field(default=1.0, metadata=spec("s", 0.01, 600.0, "... held for this long"))

    def __post_init__(self) -> None:
        validate_dataclass(self, prefix="timing.")


@dataclass(frozen=True)
class WindowStats:
    seconds: float  # s, length of the window
    periods: int
    rate_hz: float  # achieved
    late: int  # periods longer than late_factor x nominal
    missed: int  # nominal periods that had no tick of their own (sum over late periods)
    max_period_s: float


class LoopTiming:
    def __init__(self, params: TimingParams):
        self.p = params
        self.nominal = 1.0 / params.rate_hz
        self.total_periods = 0
        self.total_late = 0
        self.total_missed = 0
        self._last: float | None = None
        self._w_start: float | None = None
        self._w_periods = 0
        self._w_late = 0
        self._w_missed = 0
        self._w_max = 0.0
        self._slow_since = math.nan  # steady time since which the rate is below min_rate_fraction
        self.last_window: WindowStats | None = None

    def tick(self, now: float) -> float:
        """Record a loop period ending at `now`; returns its length (s), nominal for the first."""
        last, self._last = self._last, now
        if last is None:
            self._w_start = now
            return self.nominal
        period = now - last
        self.total_periods += 1
        self._w_periods += 1
        if period > self.p.late_factor * self.nominal:
            missed = max(0, round(period / self.nominal) - 1)
            self.total_late += 1
            self.total_missed += missed
            self._w_late += 1
            self._w_missed += missed
        self._w_max = max(self._w_max, period)
        return period

    def window(self, now: float) -> WindowStats:
        """Summarise the periods since the last call and start a new window."""
        start = self._w_start if self._w_start is not None else now
        seconds = max(now - start, 1e-9)
        w = WindowStats(seconds, self._w_periods, self._w_periods / seconds, self._w_late, self._w_missed,
                        self._w_max)
        self._w_start, self._w_periods, self._w_late, self._w_missed, self._w_max = now, 0, 0, 0, 0.0
        # Rate from the last tick, not the window end: a loop that stopped altogether is slow too.
        if w.rate_hz < self.p.min_rate_fraction * self.p.rate_hz:
            if math.isnan(self._slow_since):
                self._slow_since = start
        else:
            self._slow_since = math.nan
        self.last_window = w
        return w

    def slow_for(self, now: float) -> float:
        """How long (s) the loop has been below min_rate_fraction x nominal (0 when it is not)."""
        return 0.0 if math.isnan(self._slow_since) else now - self._slow_since

    def health(self, now: float) -> tuple[int, str]:
        w = self.last_window
        if w is None or (w.periods == 0 and self._last is None):
            return OK, "no periods yet"
        p = self.p
        if self.slow_for(now) >= p.overrun_s:
            return ERROR, (f"cannot keep up: {w.rate_hz:.0f} Hz of {p.rate_hz:g} Hz for "
                           f"{self.slow_for(now):.1f} s")
        late_frac = w.late / w.periods if w.periods else 1.0
        if w.rate_hz < (1.0 - p.rate_tolerance) * p.rate_hz or late_frac > p.late_fraction_warn:
            return WARN, f"loop late: {w.rate_hz:.0f} Hz of {p.rate_hz:g} Hz, {100 * late_frac:.1f} % periods late"
        return OK, f"{w.rate_hz:.0f} Hz"

    def values(self) -> dict[str, float | int]:
        w = self.last_window
        return {
            "rate_hz_achieved": w.rate_hz if w else math.nan, "rate_hz_nominal": self.p.rate_hz,
            "window_s": w.seconds if w else math.nan, "late_periods_window": w.late if w else 0,
            "max_period_ms_window": 1e3 * w.max_period_s if w else math.nan,
            "late_periods": self.total_late, "missed_periods": self.total_missed, "periods": self.total_periods,
        }


class AgeStats:
    """Distribution of an age (s) per sample over a window: median, p99, max, count over a limit."""

    def __init__(self, limit_s: float, capacity: int = 8192):
        self.limit = limit_s
        self._buf = [0.0] * capacity
        self._n = 0
        self.total = 0
        self.total_over = 0

    def add(self, age: float) -> None:
        if self._n < len(self._buf):
            self._buf[self._n] = age
            self._n += 1
        self.total += 1
        if age > self.limit:
            self.total_over += 1

    def window(self) -> dict[str, float | int]:
        """Summary of the window, then a new window."""
        xs = sorted(self._buf[: self._n])
        self._n = 0
        if not xs:
            return {"age_ms_median": math.nan, "age_ms_p99": math.nan, "age_ms_max": math.nan,
                    "age_over_limit": self.total_over}
        return {"age_ms_median": 1e3 * xs[len(xs) // 2], "age_ms_p99": 1e3 * xs[min(len(xs) - 1, int(0.99 * len(xs)))],
                "age_ms_max": 1e3 * xs[-1], "age_over_limit": self.total_over}
