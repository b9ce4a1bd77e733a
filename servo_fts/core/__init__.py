"""The ROS-free core: plant, faults, control laws, simulator, metrics. No rclpy here."""
