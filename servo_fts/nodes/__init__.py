"""ROS 2 nodes of servo_fts: driver (motor backend), controller (the core SpeedController), eta_monitor.

The nodes are thin: all control, plant and estimation code lives in servo_fts.core (no rclpy).
"""
