"""The bag storage format: rosbag2 (metadata.yaml v9) directories with one MCAP file. No ROS needed.

* `writer`  - BagWriter (mcap.writer underneath; schemas and RIHS01 hashes from the rosbags typestore).
* `reader`  - BagReader: the mcap library's summary, CRC-checked chunks, a columnar index of messages.
* `cdr`     - numpy decoding of our message types from that index (fallback: rosbags' deserializer).
* `reindex` - rebuild a bag whose recorder was killed or whose file is damaged (mcap stream reading).
"""
