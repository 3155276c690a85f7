"""The ROS-free state of a live stream: frame ordering, gaps, stale frames and stamped
calibration updates (:mod:`.session`). The nodes convert messages and call it."""
