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

"""A managed node spun by servo_fts.nodes.runtime.spin, for test_ros_executor.py.

It has what the product nodes rely on: the lifecycle services, a lifecycle publisher fed by a
1 kHz steady timer created in on_configure, a plain service, a runtime parameter, a subscription
and a `safe_stop()` that publishes once more (so a stop that invalidated the context first fails).
"""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from servo_fts.nodes import runtime


class Probe(LifecycleNode):
    def __init__(self) -> None:
        super().__init__("probe")
        self.declare_parameter("gain", 1.0)
        self.count = 0
        self.echoed = 0
        self.pub = self.create_lifecycle_publisher(Float64, "probe_out", 10)
        self.last = self.create_publisher(Float64, "probe_last", 10)
        self.create_subscription(Float64, "probe_in", self._on_in, 10)
        self.create_service(Trigger, "~/ping", self._on_ping)
        self.timer = None

    def on_configure(self, state) -> TransitionCallbackReturn:
        self.timer = self.create_timer(1e-3, self._tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        return TransitionCallbackReturn.SUCCESS

    def _tick(self) -> None:
        self.count += 1
        self.pub.publish(Float64(data=self.count * self.get_parameter("gain").value))

    def _on_in(self, msg: Float64) -> None:
        self.echoed += 1

    def _on_ping(self, request, response):
        response.success = True
        response.message = f"ticks={self.count} echoed={self.echoed}"
        return response

    def safe_stop(self) -> None:
        self.last.publish(Float64(data=-1.0))
        print(f"safe_stop: context ok={rclpy.ok()} ticks={self.count}", flush=True)


if __name__ == "__main__":
    sys.exit(runtime.run_node(Probe))
