"""Start servo_fts nodes as child processes (own process groups) and stop them reliably.

Used by `experiment --launch`, the campaign and scripts/demo.sh; no `ros2 launch` needed. The
nodes run with this interpreter (`python -m servo_fts.nodes.<name>`), importing the same
servo_fts as the caller, with parameters from a generated params file.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import yaml

import servo_fts

NODES = ("driver", "controller", "eta_monitor")


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    root = str(Path(servo_fts.__file__).resolve().parents[1])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    env.update(extra or {})
    return env


class NodeProcess:
    def __init__(self, name: str, params: dict[str, Any], log_dir: Path, env: dict[str, str] | None = None):
        self.name = name
        log_dir.mkdir(parents=True, exist_ok=True)
        self.params_file = log_dir / f"{name}.params.yaml"
        doc = {name: {"ros__parameters": {k: v for k, v in params.items()}}}
        self.params_file.write_text(yaml.safe_dump(doc, sort_keys=False))
        self.log_path = log_dir / f"{name}.log"
        self._log = open(self.log_path, "wb")
        cmd = [sys.executable, "-m", f"servo_fts.nodes.{name}", "--ros-args", "--params-file", str(self.params_file)]
        self.proc = subprocess.Popen(cmd, env=_env(env), stdout=self._log, stderr=subprocess.STDOUT,
                                     stdin=subprocess.DEVNULL, start_new_session=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def output(self, tail: int = 2000) -> str:
        self._log.flush()
        try:
            return self.log_path.read_text(errors="replace")[-tail:]
        except OSError:
            return ""

    def stop(self, timeout: float = 5.0) -> int | None:
        for sig, wait in ((signal.SIGINT, timeout), (signal.SIGTERM, 2.0), (signal.SIGKILL, 2.0)):
            if self.proc.poll() is not None:
                break
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait)
            except subprocess.TimeoutExpired:
                continue
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)  # anything the node left behind in its group
        except (ProcessLookupError, PermissionError):
            pass
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode


class Launcher:
    """The nodes of one run; a context manager that always stops them."""

    def __init__(self, log_dir: str | Path | None = None, env: dict[str, str] | None = None):
        self.log_dir = Path(log_dir) if log_dir else Path(tempfile.mkdtemp(prefix="servo_fts_nodes_"))
        self.env = env
        self.procs: dict[str, NodeProcess] = {}

    def start(self, name: str, params: dict[str, Any]) -> NodeProcess:
        p = NodeProcess(name, params, self.log_dir, self.env)
        self.procs[name] = p
        return p

    def check(self) -> None:
        from servo_fts.bag.errors import BagError

        for name, p in self.procs.items():
            if not p.alive():
                raise BagError(f"node {name} exited with code {p.proc.returncode}:\n{p.output()}")

    def stop(self) -> None:
        for name in ("driver", *[n for n in reversed(list(self.procs)) if n != "driver"]):
            if name in self.procs:
                self.procs[name].stop()
        self.procs.clear()

    def __enter__(self) -> Launcher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def wait_until(pred: Any, timeout: float, poll: float = 0.01, check: Any = None) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        if check is not None:
            check()
        time.sleep(poll)
    return bool(pred())
