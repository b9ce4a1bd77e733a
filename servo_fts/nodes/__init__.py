"""ROS 2 nodes of servo_fts: driver (motor backend), controller (the core SpeedController), eta_monitor.

The nodes are thin: all control, plant and estimation code lives in servo_fts.core (no rclpy).
"""

import os

# Before numpy loads OpenBLAS: a node's matrices are tiny (the plant's 2x2 ZOH step), and
# OpenBLAS's worker threads spin-wait between calls, which cost a 1 kHz node up to half a core
# for nothing (docs/ros.md, "CPU and executor"). An explicit setting from the environment wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
