"""`bringup`: driver, controller and eta_monitor in one process (a convenience; tests use separate processes).

Parameters are given per node with the usual remapping syntax, e.g.

    bringup --ros-args -p driver:lockstep:=true -p controller:controller_type:=pi

(`<node>:<param>:=value` addresses one node; plain `-p name:=value` reaches all three).
`--multithreaded` spins them on a MultiThreadedExecutor instead of one thread.
"""

from __future__ import annotations

import sys

import rclpy
from rclpy.utilities import remove_ros_args

from servo_fts.nodes.controller import ControllerNode
from servo_fts.nodes.driver import DriverNode
from servo_fts.nodes.eta_monitor import EtaMonitorNode
from servo_fts.nodes.runtime import spin


def main(args=None) -> None:
    argv = sys.argv if args is None else args
    multithreaded = "--multithreaded" in remove_ros_args(argv)
    rclpy.init(args=argv)
    nodes = []
    try:
        for factory in (DriverNode, ControllerNode, EtaMonitorNode):
            nodes.append(factory())
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
        sys.exit(2)
    spin(nodes, multithreaded=multithreaded)


if __name__ == "__main__":
    main()
