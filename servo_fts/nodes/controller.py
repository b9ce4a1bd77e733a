"""The `controller` node: the core SpeedController, one step per received joint_states message.

Subscribes joint_states (velocity of the first joint, rad/s -> rpm), setpoint_rpm (Float64, rpm).
Publishes  voltage_command (Float64, V), eta_hat (Float64), controller_signals
           (Float64MultiArray, layout.dim[0].label = "u,s,s_dot,u_eq,u_sw,eta_hat,x1,x2,r"),
           /diagnostics.

Parameter changes (controller_type, any `<law>.<gain>`, u_limit, handover_tau,
differentiator.*, setpoint_rpm, feedback_timeout) are gathered in the on-set-parameters
callback, validated as one whole new configuration by building the core objects from it, and
swapped in at the top of the next control cycle (never half-applied). A change of law or gains
goes through `SpeedController.switch`, which seeds the new law from the last applied voltage and
fades the residual step with handover_tau (bumpless).

Safety: the output is limited to +-u_limit (and non-finite outputs become 0 V); a non-finite
measurement is rejected by the core (output held); no valid feedback for longer than
feedback_timeout (steady clock, so it also fires when /clock stops) -> 0 V published from a
timer and ERROR on /diagnostics; when feedback returns (e.g. a restarted driver) the controller
resets its state and resumes from 0 V. With use_sim_time (a lock-step driver, which only moves
the motor on a command) the watchdog reports ERROR but publishes no 0 V of its own: an extra
command would be an extra plant step. If no 0 V reached the motor meanwhile, a sim-time controller
resumes without a reset (unless the sample time went backwards: a new driver).
"""

from __future__ import annotations

import math
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from rcl_interfaces.msg import ParameterType, SetParametersResult
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from servo_fts.core.controller import ControllerConfig, SpeedController
from servo_fts.core.differentiator import DifferentiatorParams
from servo_fts.core.gainsets import GAIN_SETS, gain_set_path, load_gain_set, read_params_file
from servo_fts.core.laws import LAW_NAMES, LAWS, make_gains, make_law
from servo_fts.core.plant import RPM_PER_RAD_S, PMSParams
from servo_fts.nodes import msgs
from servo_fts.nodes.params import NamedRefusalNode, declare, declare_dataclass, descriptor, finite
from servo_fts.nodes.runtime import PASS_THROUGH, run_node

U_LIMIT_MAX = 2.5  # V, the PMS input range
SETPOINT_MAX = 5000.0  # rpm
RUNTIME_READ_ONLY = ("gain_set", "rate_hz")


@dataclass(frozen=True)
class ActiveConfig:
    """Everything one control cycle uses, validated together; swapped as one object."""

    law: str
    gains: dict[str, Any]  # law -> gains dataclass
    core: ControllerConfig
    setpoint_rpm: float
    feedback_timeout: float
    values: dict[str, Any] = field(default_factory=dict, compare=False)  # the parameter values it came from


def build_config(values: dict[str, Any], dt: float, plant: PMSParams) -> ActiveConfig:
    """Validate a complete set of parameter values by constructing the core objects; ValueError names the bad one."""
    law = values["controller_type"]
    if not isinstance(law, str) or law not in LAW_NAMES:
        raise ValueError(f"controller_type: unknown law {law!r}, expected one of {LAW_NAMES}")
    gains = {}
    for name in LAWS:
        prefix = name + "."
        gains[name] = make_gains(name, {k[len(prefix):]: v for k, v in values.items() if k.startswith(prefix)})
    u_limit = values["u_limit"]
    if not finite(u_limit) or not (0.0 < u_limit <= U_LIMIT_MAX):
        raise ValueError(f"u_limit: must be in (0, {U_LIMIT_MAX}] V, got {u_limit!r}")
    r = values["setpoint_rpm"]
    if not finite(r) or abs(r) > SETPOINT_MAX:
        raise ValueError(f"setpoint_rpm: must be a finite speed within +-{SETPOINT_MAX:g} rpm, got {r!r}")
    timeout = values["feedback_timeout"]
    if not finite(timeout) or timeout <= 0.0:
        raise ValueError(f"feedback_timeout: must be a positive time in s, got {timeout!r}")
    diff = DifferentiatorParams(kind=values["differentiator.kind"], bandwidth=values["differentiator.bandwidth"],
                                lipschitz=values["differentiator.lipschitz"])
    try:
        core = ControllerConfig(law, float(u_limit), dt, float(values["handover_tau"]), diff)
    except ValueError as exc:
        raise ValueError(str(exc)) from None
    make_law(law, gains[law], plant, core.u_limit)  # the law itself must be constructible
    return ActiveConfig(law, gains, core, float(r), float(timeout), dict(values))


class ControllerNode(NamedRefusalNode):
    def __init__(self, **kwargs: Any):
        super().__init__("controller", **kwargs)
        P = ParameterType
        v: dict[str, Any] = {}
        v["gain_set"] = declare(self, "gain_set", "retuned", descriptor(
            f"gain set for the defaults of every <law>.<gain>: one of {GAIN_SETS} or a params-file path "
            "(explicit parameters / --params-file override it)", P.PARAMETER_STRING, read_only=True))
        gain_set = load_gain_set(v["gain_set"])  # raises naming the file
        file_params = read_params_file(gain_set_path(v["gain_set"]))
        default_law = file_params.get("controller_type", "adftsmc2")
        v["controller_type"] = declare(self, "controller_type", default_law, descriptor(
            f"control law, one of {', '.join(LAW_NAMES)}", P.PARAMETER_STRING,
            additional_constraints=f"one of {LAW_NAMES}"))
        v["setpoint_rpm"] = declare(self, "setpoint_rpm", 0.0, descriptor(
            "speed set point [rpm] (also settable on the setpoint_rpm topic)", P.PARAMETER_DOUBLE,
            -SETPOINT_MAX, SETPOINT_MAX))
        v["u_limit"] = declare(self, "u_limit", U_LIMIT_MAX, descriptor(
            "output voltage limit +-u_limit, must be > 0 [V]", P.PARAMETER_DOUBLE, 0.0, U_LIMIT_MAX,
            additional_constraints=f"(0, {U_LIMIT_MAX}] V"))
        v["rate_hz"] = declare(self, "rate_hz", 1000.0, descriptor(
            "control rate the discretization assumes; must equal the driver's rate_hz [Hz]",
            P.PARAMETER_DOUBLE, 1.0, 1e5, read_only=True))
        v["feedback_timeout"] = declare(self, "feedback_timeout", 0.1, descriptor(
            "no valid joint_states for this long -> 0 V and ERROR [s]", P.PARAMETER_DOUBLE, 1e-3, 60.0))
        v["handover_tau"] = declare(self, "handover_tau", ControllerConfig().handover_tau, descriptor(
            "decay time of the residual voltage step after a law/gain switch [s]", P.PARAMETER_DOUBLE, 0.0, 10.0))
        v["diagnostics_period_s"] = declare(self, "diagnostics_period_s", 0.5, descriptor(
            "period of /diagnostics [s]", P.PARAMETER_DOUBLE, 0.05, 60.0, read_only=True))
        diff = declare_dataclass(self, DifferentiatorParams, "differentiator.", DifferentiatorParams(),
                                 extra_doc={"kind": "one of filtered, levant"})
        v.update({"differentiator." + k: x for k, x in diff.items()})
        for law, entry in LAWS.items():
            vals = declare_dataclass(self, entry.gains, law + ".", gain_set[law],
                                     extra_doc={"regressor": "one of physical, literal",
                                                "projection": "keep eta_hat in [0, 1]"})
            v.update({f"{law}.{k}": x for k, x in vals.items()})

        self.plant = PMSParams()
        self.dt = 1.0 / v["rate_hz"]
        self._lock = threading.Lock()
        self.config = build_config(v, self.dt, self.plant)  # raises naming the bad parameter
        self._pending: ActiveConfig | None = None
        self._pending_setpoint = False  # setpoint_rpm was among the parameters set since the last swap
        self.ctrl = SpeedController(self.config.core, self.config.gains[self.config.law], self.plant)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self.setpoint = self.config.setpoint_rpm
        self.steps = 0
        self.rejected = 0
        self.switches = 0
        self.timeouts = 0
        self.last_switch = ""
        self.tripped = False
        self.duplicates = 0
        self.errors = 0
        self._last_stamp: tuple[int, int] | None = None
        self._last_valid_wall = time.monotonic()
        self._last_u = 0.0
        self._last_eta = math.nan
        self._started = False  # no valid feedback yet: the watchdog only trips after the first one
        self._zeroed = False  # a forced 0 V was sent while tripped (the motor saw it)

        self.pub_u = self.create_publisher(Float64, "voltage_command", msgs.CONTROL_QOS)
        self.pub_eta = self.create_publisher(Float64, "eta_hat", msgs.SIGNAL_QOS)
        self.pub_sig = self.create_publisher(Float64MultiArray, "controller_signals", msgs.SIGNAL_QOS)
        # One message of each kind, reused (rclpy serializes at publish()).
        self._u_msg = Float64()
        self._eta_msg = Float64()
        self._sig_msg = msgs.new_signals_msg()
        self.pub_diag = self.create_publisher(msgs.DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, msgs.CONTROL_QOS)
        self.create_subscription(Float64, "setpoint_rpm", self._on_setpoint, 10)
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(0.01, self._watchdog, clock=steady)
        self.create_timer(v["diagnostics_period_s"], self._publish_diagnostics, clock=steady)
        self.get_logger().info(f"controller: {self.config.law} (gain set {v['gain_set']}) at {v['rate_hz']:g} Hz")

    # -- parameters: gather, validate whole, swap at the next cycle ---------------------------
    def _on_set_parameters(self, parameters) -> SetParametersResult:
        with self._lock:
            base = self._pending if self._pending is not None else self.config
            values = dict(base.values)
            for p in parameters:
                if p.name in PASS_THROUGH:
                    continue
                if p.name not in values:
                    return SetParametersResult(successful=False, reason=f"{p.name}: cannot be changed at runtime")
                values[p.name] = p.value
            try:
                new = build_config(values, self.dt, self.plant)
            except (ValueError, TypeError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
            self._pending = new
            if any(p.name == "setpoint_rpm" for p in parameters):
                # Applied even when equal to the old parameter value: the topic may have moved
                # the set point meanwhile, and `param set` must win.
                self._pending_setpoint = True
        return SetParametersResult(successful=True)

    def _apply_pending(self) -> None:
        with self._lock:
            new, self._pending = self._pending, None
            setpoint_set, self._pending_setpoint = self._pending_setpoint, False
        if new is None:
            return
        old = self.config
        if setpoint_set:
            self.setpoint = new.setpoint_rpm
        self.config = new
        gains = new.gains[new.law]
        if new.core == old.core and gains == old.gains[old.law]:
            return
        self.ctrl.reconfigure(new.core, gains)
        self.switches += 1
        self.last_switch = f"{old.law}->{new.law}" if new.law != old.law else f"{new.law} reconfigured"
        self.get_logger().info(f"switched: {self.last_switch}")

    # -- the loop -----------------------------------------------------------------------------
    def _on_setpoint(self, msg: Float64) -> None:
        r = float(msg.data)
        if math.isfinite(r) and abs(r) <= SETPOINT_MAX:
            self.setpoint = r
        else:
            self.get_logger().warning(f"setpoint_rpm: refused {r!r} (must be finite, within +-{SETPOINT_MAX:g} rpm)")

    def _on_joint_states(self, msg: JointState) -> None:
        self._apply_pending()
        st = (msg.header.stamp.sec, msg.header.stamp.nanosec)
        if st == self._last_stamp and (not self.tripped or self._sim_time()):
            # The same sample again: a lock-step driver re-publishes its last measurement while it
            # waits for a command. Answering twice would advance the motor twice (also after a
            # watchdog trip: with sim time a trip is no sign of a new driver).
            self.duplicates += 1
            return
        went_back = self._last_stamp is not None and st < self._last_stamp
        self._last_stamp = st
        v = msg.velocity[0] if len(msg.velocity) > 0 else math.nan
        y = v * RPM_PER_RAD_S if math.isfinite(v) else math.nan
        if math.isfinite(y) and self.tripped:
            self.tripped = False
            if self._zeroed or went_back or not self._sim_time():
                # Feedback is back after a timeout (e.g. a restarted driver): the motor saw 0 V meanwhile.
                self.ctrl.reset()
                self.get_logger().info("feedback restored: controller reset, resuming")
            else:
                # Lock-step: only the wall clock stalled; the plant waited for this very answer.
                self.get_logger().info("feedback restored (sim time, no 0 V was applied): resuming")
            self._zeroed = False
        try:
            out = self.ctrl.step(y, self.setpoint)
        except (ArithmeticError, ValueError) as exc:
            # A law whose state blew up (e.g. absurd but in-range gains): 0 V, start afresh.
            self.get_logger().error(f"control step failed ({exc}): 0 V, controller reset")
            self.ctrl.reset()
            self.errors += 1
            self._u_msg.data = 0.0
            self.pub_u.publish(self._u_msg)
            return
        self.steps += 1
        if out.valid:
            self._last_valid_wall = time.monotonic()
            self._started = True
        else:
            self.rejected += 1
        if self.tripped:
            u = 0.0
            self._zeroed = True
        else:
            u = self._safe(out.u)
        self._last_u = u
        self._last_eta = out.eta_hat
        self._u_msg.data = u
        self.pub_u.publish(self._u_msg)
        self._eta_msg.data = float(out.eta_hat)
        self.pub_eta.publish(self._eta_msg)
        msgs.set_signals(self._sig_msg, (u, *out[1:8], self.setpoint))
        self.pub_sig.publish(self._sig_msg)

    def _sim_time(self) -> bool:
        return bool(self.get_parameter("use_sim_time").value)

    def _safe(self, u: float) -> float:
        lim = self.config.core.u_limit
        if not math.isfinite(u):
            return 0.0
        return -lim if u < -lim else (lim if u > lim else u)

    def _watchdog(self) -> None:
        if not self._started:
            return
        silent = time.monotonic() - self._last_valid_wall
        if silent > self.config.feedback_timeout:
            sim = self._sim_time()
            if not self.tripped:
                self.tripped = True
                self.timeouts += 1
                self.get_logger().error(
                    f"no valid feedback for {silent:.3f} s (feedback_timeout {self.config.feedback_timeout:g} s): "
                    + ("sim time: ERROR only, no 0 V published (the plant waits for the next answer)" if sim
                       else "commanding 0 V"))
                self._publish_diagnostics()
            if sim:
                # A lock-step driver steps once per command: a 0 V of our own would be an
                # unmeasured extra plant step (and the plant does not move without commands).
                return
            self._last_u = 0.0
            self._zeroed = True
            self._u_msg.data = 0.0
            self.pub_u.publish(self._u_msg)

    def _publish_diagnostics(self) -> None:
        silent = time.monotonic() - self._last_valid_wall
        if self.tripped:
            level, message = msgs.ERROR, f"no feedback for {silent:.2f} s: output 0 V"
            if self._sim_time():
                message = f"no feedback for {silent:.2f} s (sim time: no 0 V published)"
        elif not self._started:
            level, message = msgs.WARN, "waiting for joint_states"
        else:
            level, message = msgs.OK, "running"
        values = {
            "controller_type": self.config.law, "setpoint_rpm": self.setpoint, "u": self._last_u,
            "u_limit": self.config.core.u_limit, "eta_hat": self._last_eta, "steps": self.steps,
            "rejected_measurements": self.rejected, "duplicates": self.duplicates, "step_errors": self.errors,
            "timeouts": self.timeouts, "switches": self.switches,
            "last_switch": self.last_switch, "feedback_age_s": silent,
        }
        st = msgs.status("servo_fts: controller", level, message, values)
        self.pub_diag.publish(msgs.diagnostic_array(self.get_clock().now().to_msg(), [st]))


def main(args=None) -> None:
    sys.exit(run_node(ControllerNode, args))


if __name__ == "__main__":
    main()

