"""ROS 1 (rospy) on the pure-Python driver: RosAria's interface for one robot (`node`), the pieces of its
messages that need no ROS (`convert`, `params`), RosAria's BumperState made at run time (`messages`).

The formation on ROS: its topics from a tick (`formation`, no ROS import), published by `run --ros`'s
listener (`listener`), written as bags from a run folder by `export` (`bag`, with rosbags, no ROS).
Only `node`, `messages` and `listener` import rospy, only `bag` rosbags; the CLI imports them in `main`.
"""
