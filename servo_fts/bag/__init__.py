"""Experiments recorded to rosbag2 MCAP bags, replayed and evaluated offline (issue 4).

* `writer`   - BagWriter: a rosbag2 (metadata.yaml version 9) directory with one chunked, indexed
               .mcap file, ros2msg schemas, CDR messages; no ROS needed.
* `reader`   - BagReader: fast offline reading (raw records, numpy CDR decoding of our types).
* `reindex`  - make a bag whose recorder was killed readable again (keeps every complete chunk).
* `record`   - the rclpy recorder (raw subscriptions, a writer thread fed by a queue).
* `experiment` - one scripted experiment / the chapter-5 campaign against running nodes.
* `analyze`  - metrics, comparison tables and figures from bags.
* `replay`   - republish a bag with its original timing.
"""
