"""ROS 1 (rospy) on the pure-Python driver: RosAria's interface for one robot (`node`), the pieces of its
messages that need no ROS (`convert`, `params`), RosAria's BumperState made at run time (`messages`).

Only `node` and `messages` import rospy; nothing else in the package imports this area.
"""
