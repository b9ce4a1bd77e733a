"""servo_fts: fault-tolerant sliding-mode speed control of a DC servo (ROS 2 Jazzy)."""

__version__ = "0.1.0"
