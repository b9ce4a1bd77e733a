"""Command-line tools of the ROS-free core: `simulate` (one scenario) and `campaign` (ch. 5)."""
