"""ROS tools around bags: `record` (raw DDS subscriptions into a bag), `replay`, the topic table.

* `topics`    - the servo_fts topics, their types and the QoS they are recorded with.
* `record`    - the rclpy recorder (raw subscriptions, a take thread and a writer thread).
* `replay`    - republish a bag with its original timing.
* `rosutil`   - rclpy init with strict options, ParamClient (parameters of other nodes).
* `synthetic` - a stand-in publisher of every topic (tests, bench).
"""
