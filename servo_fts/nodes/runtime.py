"""What every node executable shares: spinning until a clean stop, and turning user errors into one line.

`run_node(factory)` is the body of each node's `main`; `spin(nodes)` runs nodes until Ctrl-C or
SIGTERM and destroys them.
"""

from __future__ import annotations

import gc
import sys

import rclpy
from rclpy.executors import ExternalShutdownException

PASS_THROUGH = ("use_sim_time",)  # rclpy's own parameters: not ours to refuse


def spin(nodes, multithreaded: bool = False) -> None:
    """Spin `nodes` until Ctrl-C / SIGTERM, then destroy them and shut rclpy down quietly."""
    from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

    ex = MultiThreadedExecutor() if multithreaded else SingleThreadedExecutor()
    for n in nodes:
        ex.add_node(n)
    # Each 1 kHz period allocates a few short-lived messages; the cyclic collector's passes over
    # everything setup created are what show up as millisecond period outliers. Freeze the setup
    # objects and collect the young generation less often (the loop builds no reference cycles).
    gc.collect()
    gc.freeze()
    gc.set_threshold(20_000, 50, 100)
    try:
        ex.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        for n in nodes:
            n.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()


def run_node(factory, args=None) -> int:
    rclpy.init(args=args)
    try:
        node = factory()
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    spin([node])
    return 0


