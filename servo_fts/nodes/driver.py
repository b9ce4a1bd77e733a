"""The `driver` node: the motor side of the loop, behind a `Backend` (servo_fts.backends).

Publishes  joint_states (sensor_msgs/JointState: "pms_motor", position rad, velocity rad/s),
           applied_voltage (std_msgs/Float64, V: what reached the amplifier), /diagnostics,
           /clock (rosgraph_msgs/Clock, lock-step mode only).
Subscribes voltage_command (std_msgs/Float64, V).

Modes
* real time (lockstep:=false): a timer at rate_hz; each tick applies the latest command (0 V
  before the first one; non-finite commands count as 0 V), steps the backend one period and
  publishes the measurement. No command for longer than `command_timeout` (a dead controller)
  -> 0 V, counted, ERROR on /diagnostics; the next command resumes normal operation.
* lock-step (lockstep:=true): one backend step per published sample: after publishing sample k
  the driver takes exactly one command as its answer; further commands before sample k+1 are
  dropped and counted (`extra_commands`). Each accepted command is followed by /clock with the new
  sim time and the measurement. The first measurement is published at start and re-published
  every `lockstep_republish_s` while no command arrives, so a late controller can start the
  exchange. Runs do not depend on machine load.

Faults: the fault.* parameters can be changed at runtime; a change is validated as a whole
FaultState and applied at the top of the next period, or, when `fault.at` is set in the same
request or before it, to a backend time still ahead, at the first period starting at or after it (how a
lock-step experiment places a fault exactly on its sample, whatever the machine's load).
fault.sensor_stuck = NaN means not stuck.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from typing import Any

from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.clock import Clock as RclClock
from rclpy.clock import ClockType
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from servo_fts.backends import Backend, Sample, SimBackend
from servo_fts.core.faults import FaultState
from servo_fts.core.plant import PMSParams, SensorParams
from servo_fts.nodes import msgs
from servo_fts.nodes.params import NamedRefusalNode, declare, declare_dataclass, descriptor, field_descriptors
from servo_fts.nodes.runtime import PASS_THROUGH, run_node

BACKENDS = ("sim", "serial")
FAULT_FIELDS = ("eta", "actuator_effectiveness", "actuator_bias", "sensor_gain", "sensor_bias", "sensor_stuck",
                "component_model")
SERIAL_DEFAULTS: dict[str, Any] = {
    "serial.port": "/dev/ttyUSB0", "serial.baud": 921600, "serial.tacho_v_per_krpm": 3.0,
    "serial.amp_gain": 1.0, "serial.offset_v": 0.0,
}


def _dataclass_from(cls: type, prefix: str, node_params: dict[str, Any]) -> Any:
    values = {k[len(prefix):]: v for k, v in node_params.items() if k.startswith(prefix)}
    try:
        return cls(**values)
    except ValueError as exc:
        raise ValueError(f"{prefix}{exc}") from None


def faults_from(node_params: dict[str, Any]) -> FaultState:
    """FaultState from fault.* values (NaN sensor_stuck = not stuck); raises ValueError naming the field."""
    values = {name: node_params[f"fault.{name}"] for name in FAULT_FIELDS if f"fault.{name}" in node_params}
    stuck = values.get("sensor_stuck")
    if stuck is not None and isinstance(stuck, float) and math.isnan(stuck):
        values["sensor_stuck"] = None
    return FaultState(**values)


def make_backend(node_params: dict[str, Any]) -> Backend:
    """Create the backend named by node_params['backend'] from the driver's flat parameter dict.

    Keys: backend, rate_hz, seed, plant.*, sensor.*, fault.*, serial.*. Raises ValueError for an
    unknown backend name or an invalid parameter (the message names it).
    """
    name = node_params.get("backend", "sim")
    rate = float(node_params.get("rate_hz", 1000.0))
    if not (math.isfinite(rate) and rate > 0.0):
        raise ValueError(f"rate_hz: must be a positive rate in Hz, got {rate!r}")
    dt = 1.0 / rate
    if name == "sim":
        return SimBackend(
            _dataclass_from(PMSParams, "plant.", node_params), _dataclass_from(SensorParams, "sensor.", node_params),
            dt=dt, seed=int(node_params.get("seed", 0)), faults=faults_from(node_params),
        )
    if name == "serial":
        # ---- serial backend (owned by servo_fts.hw; imported lazily so 'sim' needs no pyserial) ----
        from servo_fts.hw.backend import SerialBackend

        return SerialBackend(
            port=node_params.get("serial.port", SERIAL_DEFAULTS["serial.port"]),
            baud=int(node_params.get("serial.baud", SERIAL_DEFAULTS["serial.baud"])),
            tacho_v_per_krpm=float(node_params.get("serial.tacho_v_per_krpm",
                                                   SERIAL_DEFAULTS["serial.tacho_v_per_krpm"])),
            amp_gain=float(node_params.get("serial.amp_gain", SERIAL_DEFAULTS["serial.amp_gain"])),
            offset_v=float(node_params.get("serial.offset_v", SERIAL_DEFAULTS["serial.offset_v"])),
            dt=dt,
            sensor=_dataclass_from(SensorParams, "sensor.", node_params),
            u_limit=float(node_params.get("plant.u_max", 2.5)),
            faults=faults_from(node_params),
        )
        # ---- end serial ----
    raise ValueError(f"backend: unknown backend {name!r}, expected one of {BACKENDS}")


class DriverNode(NamedRefusalNode):
    def __init__(self, **kwargs: Any):
        super().__init__("driver", **kwargs)
        P = ParameterType
        ro = True
        self.params: dict[str, Any] = {}
        self.params["backend"] = declare(self, "backend", "sim", descriptor(
            f"motor backend, one of {BACKENDS}", P.PARAMETER_STRING, read_only=ro))
        self.params["rate_hz"] = declare(self, "rate_hz", 1000.0, descriptor(
            "sample rate of the real-time loop and period of one backend step [Hz]", P.PARAMETER_DOUBLE, 1.0, 1e5,
            read_only=ro))
        self.params["lockstep"] = declare(self, "lockstep", False, descriptor(
            "true: one backend step per received command, publish /clock (sim time)", P.PARAMETER_BOOL, read_only=ro))
        self.params["seed"] = declare(self, "seed", 0, descriptor("seed of the sim tacho noise", P.PARAMETER_INTEGER,
                                                                   read_only=ro))
        self.params["lockstep_republish_s"] = declare(self, "lockstep_republish_s", 0.2, descriptor(
            "lock-step: re-publish the last measurement after this long without a command [s]",
            P.PARAMETER_DOUBLE, 0.01, 10.0, read_only=ro))
        self.params["command_timeout"] = declare(self, "command_timeout", 0.1, descriptor(
            "real time: no voltage_command for longer than this -> 0 V and ERROR [s]", P.PARAMETER_DOUBLE,
            0.0, 10.0, read_only=ro, additional_constraints="(0, 10] s"))
        if not (self.params["command_timeout"] > 0.0):
            raise ValueError(f"command_timeout: must be in (0, 10] s, got {self.params['command_timeout']!r}")
        self.params["diagnostics_period_s"] = declare(self, "diagnostics_period_s", 1.0, descriptor(
            "period of /diagnostics [s]", P.PARAMETER_DOUBLE, 0.05, 60.0, read_only=ro))
        for prefix, cls in (("plant.", PMSParams), ("sensor.", SensorParams)):
            for k, v in declare_dataclass(self, cls, prefix, read_only=ro).items():
                self.params[prefix + k] = v
        for name, default in SERIAL_DEFAULTS.items():
            ptype = P.PARAMETER_STRING if isinstance(default, str) else (
                P.PARAMETER_INTEGER if isinstance(default, int) else P.PARAMETER_DOUBLE)
            self.params[name] = declare(self, name, default, descriptor(f"serial backend: {name[7:]}", ptype,
                                                                        read_only=ro))
        # Faults: changeable at runtime.
        for name, desc in field_descriptors(FaultState, "fault.").items():
            self.params[name] = declare(self, name, getattr(FaultState(), name[6:]), desc)
        self.params["fault.sensor_stuck"] = declare(self, "fault.sensor_stuck", math.nan, descriptor(
            "tacho reading stuck at this value; NaN = not stuck [rpm]", P.PARAMETER_DOUBLE))
        self.params["fault.at"] = declare(self, "fault.at", -1.0, descriptor(
            "apply the fault.* values set with it at this backend time [s]; < 0 or past = next period",
            P.PARAMETER_DOUBLE))

        self.backend = make_backend(self.params)  # raises with the parameter name
        self.faults = faults_from(self.params)
        self._pending_faults: FaultState | None = None
        self._pending_at = -1.0  # s, backend time at which _pending_faults take effect
        self._lock = threading.Lock()
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.lockstep = bool(self.params["lockstep"])
        self.steps = 0
        self.commands = 0
        self.bad_commands = 0
        self.fault_changed_at = math.nan
        self.extra_commands = 0  # lock-step: commands beyond the one answer per sample (dropped)
        self.command_timeouts = 0  # real time: how often commands stopped for > command_timeout
        self.timeout_ticks = 0  # real time: periods run at 0 V because no command was fresh
        self.timed_out = False
        self._u = 0.0
        self._last_cmd_wall = time.monotonic()  # before the first command: the time since start counts
        self._first_cmd = False
        self._awaiting_answer = False  # lock-step: the last published sample has not been answered yet
        self._last_pub_wall = 0.0
        self._last_sample: Sample = self.backend.read()

        # One message of each kind, reused: rclpy serializes at publish(), so only the data fields change.
        self._js = JointState()
        self._js.name = [msgs.JOINT_NAME]
        self._js.position = [0.0]
        self._js.velocity = [0.0]
        self._u_msg = Float64()
        self._clock_msg = Clock()
        self.pub_js = self.create_publisher(JointState, "joint_states", msgs.SIGNAL_QOS)
        self.pub_u = self.create_publisher(Float64, "applied_voltage", msgs.SIGNAL_QOS)
        self.pub_diag = self.create_publisher(msgs.DiagnosticArray, "/diagnostics", 10)
        self.pub_clock = self.create_publisher(Clock, "/clock", 10) if self.lockstep else None
        self._cmd_sub = self.create_subscription(Float64, "voltage_command", self._on_command, msgs.CONTROL_QOS)
        # The driver is the time source: its timers run on the steady clock, never on /clock (with
        # use_sim_time a lock-step driver would otherwise wait for itself).
        steady = RclClock(clock_type=ClockType.STEADY_TIME)
        if self.lockstep:
            self.create_timer(self.params["lockstep_republish_s"] / 2.0, self._lockstep_idle, clock=steady)
            self._publish(self._last_sample)
            self._awaiting_answer = True
        else:
            self.create_timer(1.0 / self.params["rate_hz"], self._tick, clock=steady)
        self.create_timer(self.params["diagnostics_period_s"], self._publish_diagnostics, clock=steady)
        self.get_logger().info(
            f"driver: backend={self.params['backend']} {'lock-step' if self.lockstep else 'real-time'} "
            f"at {self.params['rate_hz']:g} Hz")

    # -- parameters -----------------------------------------------------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        candidate = {}
        for p in parameters:
            if p.name in PASS_THROUGH:
                continue
            if not p.name.startswith("fault."):
                return SetParametersResult(successful=False, reason=f"{p.name}: cannot be changed at runtime")
            candidate[p.name] = p.value
        if not candidate:
            return SetParametersResult(successful=True)
        with self._lock:
            merged = {**{k: v for k, v in self.params.items() if k.startswith("fault.")}, **candidate}
            stuck = merged.get("fault.sensor_stuck")
            if isinstance(stuck, float) and math.isinf(stuck):
                return SetParametersResult(successful=False,
                                           reason="fault.sensor_stuck: must be finite (or NaN = not stuck)")
            try:
                new = faults_from(merged)
            except (ValueError, TypeError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            self.params.update(candidate)
            self._pending_faults = new
            # fault.at holds for every change made while it is ahead (set it first, or atomically).
            self._pending_at = float(self.params["fault.at"])
        return SetParametersResult(successful=True)

    def _apply_pending(self) -> None:
        if self._pending_faults is None or self._last_sample.t < self._pending_at - 1e-9:
            return
        with self._lock:
            new, self._pending_faults = self._pending_faults, None
        if new != self.faults:
            self.backend.set_faults(new)
            self.faults = new
            self.fault_changed_at = self._last_sample.t
            self.get_logger().info(f"faults changed at t={self._last_sample.t:.4f} s: {new}")

    # -- the loop -------------------------------------------------------------------------
    def _on_command(self, msg: Float64) -> None:
        u = float(msg.data)
        self.commands += 1
        if self.lockstep:
            if not self._awaiting_answer:
                # Sample k is answered already: a second command (e.g. a controller's watchdog 0 V)
                # must not advance the motor a step nobody measured.
                self.extra_commands += 1
                return
            self._awaiting_answer = False
        if not math.isfinite(u):
            self.bad_commands += 1
            u = 0.0
        lim = self.backend_u_max
        self._u = -lim if u < -lim else (lim if u > lim else u)
        self._last_cmd_wall = time.monotonic()
        self._first_cmd = True
        if self.lockstep:
            self._drop_queued_commands()
            self._step()
            self._awaiting_answer = True

    def _drop_queued_commands(self) -> None:
        """Lock-step: this command answers the published sample; any already received behind it
        (a watchdog 0 V, a second publisher) would step the motor without a measurement: drop, count."""
        sub = self._cmd_sub
        try:
            with sub.handle:
                while sub.handle.take_message(sub.msg_type, sub.raw) is not None:
                    self.commands += 1
                    self.extra_commands += 1
        except Exception as exc:  # an rclpy without take_message: the flag above still holds
            self.get_logger().warning(f"cannot drain queued commands: {exc}", once=True)

    @property
    def backend_u_max(self) -> float:
        return float(self.params.get("plant.u_max", 2.5))

    def _tick(self) -> None:
        silent = time.monotonic() - self._last_cmd_wall
        if not self._first_cmd or silent > self.params["command_timeout"]:
            # The controller is gone (or not there yet): never hold its last command.
            self._u = 0.0
            self.timeout_ticks += 1
            # Before the first command this is start-up (a WARN in diagnostics), not a timeout.
            if self._first_cmd and silent > self.params["command_timeout"] and not self.timed_out:
                self.timed_out = True
                self.command_timeouts += 1
                self.get_logger().error(f"no command for {silent:.3f} s (command_timeout "
                                        f"{self.params['command_timeout']:g} s): applying 0 V")
                self._publish_diagnostics()
        elif self.timed_out:
            self.timed_out = False
            self.get_logger().info("commands resumed")
        self._step()

    def _step(self) -> None:
        self._apply_pending()
        sample = self.backend.step(self._u)
        self.steps += 1
        self._last_sample = sample
        self._publish(sample)

    def _lockstep_idle(self) -> None:
        now = time.monotonic()
        period = self.params["lockstep_republish_s"]
        if now - self._last_cmd_wall >= period and now - self._last_pub_wall >= period:
            self._publish(self._last_sample)

    def _publish(self, sample: Sample) -> None:
        js = self._js
        st = js.header.stamp
        if self.lockstep:
            ns = round(sample.t * 1e9)
            st.sec, st.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
            c = self._clock_msg.clock
            c.sec, c.nanosec = st.sec, st.nanosec
            self.pub_clock.publish(self._clock_msg)
        else:
            ns = self.get_clock().now().nanoseconds
            st.sec, st.nanosec = ns // 1_000_000_000, ns % 1_000_000_000
        self._u_msg.data = float(sample.applied_voltage)
        self.pub_u.publish(self._u_msg)
        js.position[0] = float(sample.position)
        js.velocity[0] = float(sample.velocity) if sample.ok else math.nan
        self.pub_js.publish(js)
        self._last_pub_wall = time.monotonic()

    def _publish_diagnostics(self) -> None:
        s = self._last_sample
        level, message = (msgs.OK, "running") if s.ok else (msgs.WARN, "backend reports an untrustworthy sample")
        if self.lockstep and self.steps == 0:
            message = "lock-step: waiting for the first command"
        silent = time.monotonic() - self._last_cmd_wall
        if self.timed_out:
            level, message = msgs.ERROR, f"no command for {silent:.2f} s: 0 V"
        elif not self.lockstep and not self._first_cmd:
            level, message = msgs.WARN, "waiting for the first command: 0 V"
        values: dict[str, object] = {
            "backend": self.params["backend"], "mode": "lockstep" if self.lockstep else "realtime",
            "rate_hz": self.params["rate_hz"], "steps": self.steps, "t": s.t, "commands": self.commands,
            "nonfinite_commands": self.bad_commands, "u_command": self._u, "applied_voltage": s.applied_voltage,
            "velocity_rad_s": s.velocity, "fault_changed_at": self.fault_changed_at,
            "extra_commands": self.extra_commands, "command_timeout": self.params["command_timeout"],
            "command_timeouts": self.command_timeouts, "timeout_ticks": self.timeout_ticks,
            "command_age_s": silent if self._first_cmd else math.nan,
        }
        for f in FAULT_FIELDS:
            values["fault." + f] = getattr(self.faults, f)
        health = getattr(self.backend, "health", None)
        if health is not None:
            link = health()
            values.update({"link." + k: v for k, v in link.items()})
            if link.get("state") != "up":
                level, message = msgs.ERROR, f"serial link {link.get('state')}: {link.get('last_error', '')}"
        now = msgs.stamp(s.t) if self.lockstep else self.get_clock().now().to_msg()
        self.pub_diag.publish(msgs.diagnostic_array(now, [msgs.status("servo_fts: driver", level, message, values)]))

    def destroy_node(self) -> None:
        try:
            self.backend.close()
        finally:
            super().destroy_node()


def main(args=None) -> None:
    sys.exit(run_node(DriverNode, args))


if __name__ == "__main__":
    main()
