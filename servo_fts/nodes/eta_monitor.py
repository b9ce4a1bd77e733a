"""The `eta_monitor` node: watches the component-fault estimates and says when a fault is there.

Subscribes eta_hat (Float64, the controller's adaptive estimate; NaN for laws without one),
           joint_states (speed), applied_voltage (V, what reached the amplifier).
Publishes  eta_hat_rls (Float64: its own, independent estimate, servo_fts.core.rls),
           fault_detected (Bool), /diagnostics.

Decision (times are measurement stamps, so it works in sim time and wall time alike):
* eta_det = the largest available estimate (RLS, and the controller's when it is finite).
  fault_detected becomes true once eta_det >= warn_eta has held for confirm_time; it clears
  when eta_det < warn_eta / 2 has held for confirm_time (hysteresis).
* Level: OK below warn_eta, WARN from warn_eta, ERROR from error_eta.
* The two estimates confirm each other when both are available and within disagree_eta; a
  persistent disagreement (> disagree_eta for disagree_time, as a sensor fault causes: the RLS
  sees a wrong gain, the model-based estimate does not) is reported as WARN "estimates disagree"
  (when not already ERROR it is the message; otherwise it is added to it).
* Detection latency = detection time - onset, with onset the last time eta_det was below
  warn_eta / 2. Logged and published as diagnostics values.
"""

from __future__ import annotations

import math
import sys
from typing import Any

from rcl_interfaces.msg import ParameterType
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool, Float64

from servo_fts.core.plant import RPM_PER_RAD_S, PMSParams
from servo_fts.core.rls import RlsEtaEstimator
from servo_fts.nodes import msgs
from servo_fts.nodes.params import NamedRefusalNode, declare, declare_dataclass, descriptor
from servo_fts.nodes.runtime import run_node


class EtaMonitorNode(NamedRefusalNode):
    def __init__(self, **kwargs: Any):
        super().__init__("eta_monitor", **kwargs)
        D, ro = ParameterType.PARAMETER_DOUBLE, True

        def dbl(name, default, text, low, high):
            return declare(self, name, float(default), descriptor(text, D, low, high, read_only=ro))

        self.warn_eta = dbl("warn_eta", 0.2, "eta at or above which the status is WARN [1]", 0.0, 2.0)
        self.error_eta = dbl("error_eta", 0.6, "eta at or above which the status is ERROR [1]", 0.0, 2.0)
        self.confirm_time = dbl("confirm_time", 0.2, "an estimate must stay beyond a threshold this long [s]", 0.0, 60)
        self.disagree_eta = dbl("disagree_eta", 0.3, "RLS and controller estimates disagree beyond this [1]", 0.0, 2.0)
        self.disagree_time = dbl("disagree_time", 1.0, "a disagreement must persist this long [s]", 0.0, 600.0)
        self.rate_hz = dbl("rate_hz", 1000.0, "sample rate of joint_states (the driver's rate_hz) [Hz]", 1.0, 1e5)
        self.forgetting = dbl("rls.forgetting", 0.98, "RLS forgetting factor per window [1]", 0.5, 1.0)
        self.decimation = declare(self, "rls.decimation", 20, descriptor(
            "RLS window length in samples", ParameterType.PARAMETER_INTEGER, read_only=ro))
        self.min_exc = dbl("rls.min_excitation_v", 0.2, "skip windows with |mean applied voltage| below this [V]",
                           0.0, 2.5)
        self.diag_period = dbl("diagnostics_period_s", 0.5, "period of /diagnostics [s]", 0.05, 60.0)
        if self.error_eta < self.warn_eta:
            raise ValueError(f"error_eta: {self.error_eta} must be >= warn_eta {self.warn_eta}")
        if self.decimation < 1:
            raise ValueError(f"rls.decimation: must be >= 1, got {self.decimation}")
        plant_values = declare_dataclass(self, PMSParams, "plant.", read_only=ro)
        self.plant = PMSParams(**plant_values)
        self.rls = RlsEtaEstimator(self.plant, 1.0 / self.rate_hz, int(self.decimation), self.forgetting, self.min_exc)

        self.eta_ctrl = math.nan
        self.u_applied = math.nan
        self.t = math.nan
        self.detected = False
        self.detected_at = math.nan
        self.latency = math.nan
        self.onset = math.nan
        self._above_since = math.nan
        self._below_since = math.nan
        self._disagree_since = math.nan
        self.disagree = False
        self.samples = 0

        self.pub_rls = self.create_publisher(Float64, "eta_hat_rls", 10)
        self.pub_fault = self.create_publisher(Bool, "fault_detected", 10)
        self.pub_diag = self.create_publisher(msgs.DiagnosticArray, "/diagnostics", 10)
        self.create_subscription(Float64, "eta_hat", self._on_eta, msgs.CONTROL_QOS)
        self.create_subscription(Float64, "applied_voltage", self._on_voltage, msgs.CONTROL_QOS)
        self.create_subscription(JointState, "joint_states", self._on_joint_states, msgs.CONTROL_QOS)
        self.create_timer(self.diag_period, self._publish_status, clock=Clock(clock_type=ClockType.STEADY_TIME))
        self._decimate = max(1, int(self.rate_hz * 0.01))  # publish eta_hat_rls / fault_detected at ~100 Hz

    def _on_eta(self, msg: Float64) -> None:
        self.eta_ctrl = float(msg.data)

    def _on_voltage(self, msg: Float64) -> None:
        self.u_applied = float(msg.data)

    def _on_joint_states(self, msg: JointState) -> None:
        v = msg.velocity[0] if len(msg.velocity) > 0 else math.nan
        self.t = msgs.to_sec(msg.header.stamp)
        # applied_voltage is published just before joint_states: it is the voltage of the sample
        # that ended with this measurement.
        eta_rls = self.rls.update(v * RPM_PER_RAD_S, self.u_applied)
        self.samples += 1
        self._decide(eta_rls)
        if self.samples % self._decimate == 0:
            self.pub_rls.publish(Float64(data=float(eta_rls)))
            self.pub_fault.publish(Bool(data=self.detected))

    def estimates(self) -> list[float]:
        return [e for e in (self.rls.eta, self.eta_ctrl) if math.isfinite(e)]

    def _decide(self, eta_rls: float) -> None:
        t = self.t
        est = self.estimates()
        eta_det = max(est) if est else math.nan
        if math.isfinite(eta_det):
            if eta_det >= self.warn_eta:
                if math.isnan(self._above_since):
                    self._above_since = t
                self._below_since = math.nan
            else:
                self._above_since = math.nan
                if eta_det < self.warn_eta / 2.0:
                    self.onset = t
                    if math.isnan(self._below_since):
                        self._below_since = t
            if not self.detected and math.isfinite(self._above_since) and t - self._above_since >= self.confirm_time:
                self.detected = True
                self.detected_at = t
                onset = self.onset if math.isfinite(self.onset) else self._above_since
                self.latency = t - onset
                self.get_logger().warning(
                    f"fault detected at t={t:.3f} s: eta_det={eta_det:.3f} (rls={self.rls.eta:.3f}, "
                    f"controller={self.eta_ctrl:.3f}); detection took {self.latency:.3f} s from onset")
                self._publish_status()
            elif self.detected and math.isfinite(self._below_since) and t - self._below_since >= self.confirm_time:
                self.detected = False
                self.get_logger().info(f"fault cleared at t={t:.3f} s")
        both = math.isfinite(eta_rls) and math.isfinite(self.eta_ctrl)
        if both and abs(eta_rls - self.eta_ctrl) > self.disagree_eta:
            if math.isnan(self._disagree_since):
                self._disagree_since = t
            if not self.disagree and t - self._disagree_since >= self.disagree_time:
                self.disagree = True
                self.get_logger().warning(f"estimates disagree: rls={eta_rls:.3f} controller={self.eta_ctrl:.3f}")
        else:
            self._disagree_since = math.nan
            self.disagree = False

    def _publish_status(self) -> None:
        est = self.estimates()
        eta_det = max(est) if est else math.nan
        if not math.isfinite(eta_det):
            level, message = msgs.OK, "no estimate yet (motor unexcited or no data)"
        elif eta_det >= self.error_eta:
            level, message = msgs.ERROR, f"component fault: eta {eta_det:.2f} >= {self.error_eta:g}"
        elif eta_det >= self.warn_eta:
            level, message = msgs.WARN, f"component fault: eta {eta_det:.2f} >= {self.warn_eta:g}"
        else:
            level, message = msgs.OK, "no fault"
        if self.disagree:
            level = max(level, msgs.WARN)
            message = "estimates disagree" if level == msgs.WARN else message + "; estimates disagree"
        values = {
            "eta_rls": self.rls.eta, "eta_rls_pole": self.rls.eta_pole, "eta_controller": self.eta_ctrl,
            "fault_detected": self.detected, "detected_at": self.detected_at, "detection_latency_s": self.latency,
            "estimates_agree": (not self.disagree), "t": self.t, "samples": self.samples,
            "rls_windows": self.rls.windows, "dc_gain_rpm_per_volt": self.rls.dc_gain_rpm_per_volt,
        }
        st = msgs.status("servo_fts: eta_monitor", level, message, values)
        self.pub_diag.publish(msgs.diagnostic_array(self.get_clock().now().to_msg(), [st]))
        self.pub_fault.publish(Bool(data=self.detected))


def main(args=None) -> None:
    sys.exit(run_node(EtaMonitorNode, args))


if __name__ == "__main__":
    main()
