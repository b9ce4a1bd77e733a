"""Message helpers shared by the nodes: QoS, stamps, diagnostics, the self-describing signal array."""

from __future__ import annotations

from collections.abc import Iterable, Sequence

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Float64MultiArray, MultiArrayDimension

JOINT_NAME = "pms_motor"
SIGNAL_FIELDS = ("u", "s", "s_dot", "u_eq", "u_sw", "eta_hat", "x1", "x2", "r")
SIGNAL_LABEL = ",".join(SIGNAL_FIELDS)

# The control exchange (joint_states <-> voltage_command): reliable, so lock-step never loses a
# step; shallow, because only the newest sample matters in real time.
CONTROL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE)
# Per-sample signals for recording: reliable and deep, so a recorder that lags a little loses nothing.
SIGNAL_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE)

OK, WARN, ERROR, STALE = 0, 1, 2, 3  # DiagnosticStatus levels as ints (the message field is one byte)
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def stamp(t: float) -> Time:
    # Round once in integer nanoseconds, so 1.9999999999 s carries into the seconds field.
    ns = round(t * 1e9)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def to_sec(t: Time) -> float:
    return t.sec + t.nanosec * 1e-9


def status(name: str, level: int, message: str, values: dict[str, object],
           hardware_id: str = "pms") -> DiagnosticStatus:
    return DiagnosticStatus(
        level=bytes([level]), name=name, message=message, hardware_id=hardware_id,
        values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()],
    )


def diagnostic_array(now: Time, statuses: Iterable[DiagnosticStatus]) -> DiagnosticArray:
    msg = DiagnosticArray()
    msg.header.stamp = now
    msg.status = list(statuses)
    return msg


def signals_msg(values: Sequence[float]) -> Float64MultiArray:
    msg = Float64MultiArray()
    msg.layout.dim = [MultiArrayDimension(label=SIGNAL_LABEL, size=len(SIGNAL_FIELDS), stride=len(SIGNAL_FIELDS))]
    msg.data = [float(v) for v in values]
    return msg


def new_signals_msg() -> Float64MultiArray:
    """A signals message to reuse: the layout once, data sized; fill with `set_signals`."""
    msg = signals_msg([0.0] * len(SIGNAL_FIELDS))
    return msg


def set_signals(msg: Float64MultiArray, values: Sequence[float]) -> None:
    """Write `values` (one per SIGNAL_FIELDS) into `msg.data` in place."""
    data = msg.data
    for i, v in enumerate(values):
        data[i] = float(v)


def signals_dict(msg: Float64MultiArray) -> dict[str, float]:
    """Inverse of `signals_msg`, reading the field names from the layout label."""
    names = msg.layout.dim[0].label.split(",") if msg.layout.dim else list(SIGNAL_FIELDS)
    return dict(zip(names, msg.data, strict=False))


def level_of(st: DiagnosticStatus) -> int:
    lv = st.level
    return lv[0] if isinstance(lv, (bytes, bytearray)) else int(lv)


def _fmt(v: object) -> str:
    if isinstance(v, float):
        return f"{v:.6g}"
    return str(v)
