"""rclpy helpers shared by record, experiment and replay: init, parameters over services."""

from __future__ import annotations

import signal
import threading
import time
from typing import Any

from servo_fts.bag.errors import BagError


def init_ros(args: list[str] | None = None) -> None:
    """rclpy.init without rclpy's own SIGINT handler (we close the bag ourselves)."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    if not rclpy.ok():
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)


def shutdown_ros() -> None:
    import rclpy

    if rclpy.ok():
        try:
            rclpy.shutdown()
        except Exception:
            pass


def stop_event_on_signals() -> threading.Event:
    """An Event set by SIGINT/SIGTERM (main thread only)."""
    stop = threading.Event()

    def handler(signum: int, frame: Any) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def _spin_until(executor: Any, future: Any, timeout: float) -> Any:
    end = time.monotonic() + timeout
    while not future.done() and time.monotonic() < end:
        executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))
    return future.result() if future.done() else None


class ParamClient:
    """get/set parameters of remote nodes through their rcl_interfaces services (as `ros2 param`)."""

    def __init__(self, node: Any, executor: Any):
        self.node = node
        self.executor = executor
        self._clients: dict[str, Any] = {}

    def _client(self, remote: str) -> Any:
        from rclpy.parameter_client import AsyncParameterClient

        if remote not in self._clients:
            self._clients[remote] = AsyncParameterClient(self.node, remote)
        return self._clients[remote]

    def available(self, remote: str, timeout: float = 2.0) -> bool:
        c = self._client(remote)
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if c.services_are_ready():
                return True
            self.executor.spin_once(timeout_sec=0.05)
        return c.services_are_ready()

    def get_all(self, remote: str, timeout: float = 2.0) -> dict[str, Any] | None:
        """name -> python value of every parameter of `remote`, or None when it does not answer."""
        from rclpy.parameter import parameter_value_to_python

        if not self.available(remote, timeout):
            return None
        c = self._client(remote)
        listed = _spin_until(self.executor, c.list_parameters(), timeout)
        if listed is None:
            return None
        names = sorted(listed.result.names)
        got = _spin_until(self.executor, c.get_parameters(names), timeout)
        if got is None:
            return None
        out = {}
        for name, value in zip(names, got.values, strict=False):
            v = parameter_value_to_python(value)
            out[name] = list(v) if isinstance(v, (list, tuple)) or hasattr(v, "tolist") else v
        return out

    def set(self, remote: str, values: dict[str, Any], timeout: float = 3.0) -> None:
        """Set parameters (one request, applied in order); raise BagError naming any refusal."""
        from rclpy.parameter import Parameter

        if not values:
            return
        if not self.available(remote, timeout):
            raise BagError(f"node {remote} is not running (its parameter services do not answer)")
        params = [Parameter(k, value=_param_value(v)) for k, v in values.items()]
        resp = _spin_until(self.executor, self._client(remote).set_parameters(params), timeout)
        if resp is None:
            raise BagError(f"{remote}: set_parameters timed out after {timeout} s")
        for (k, _), res in zip(values.items(), resp.results, strict=False):
            if not res.successful:
                raise BagError(f"{remote} refused {k}: {res.reason or 'no reason given'}")


def _param_value(v: Any) -> Any:
    if isinstance(v, bool) or isinstance(v, str):
        return v
    if isinstance(v, int):
        return v
    if isinstance(v, float):
        return v
    if isinstance(v, (list, tuple)):
        return list(v)
    return str(v)
