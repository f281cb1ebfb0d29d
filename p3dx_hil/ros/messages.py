"""`rosaria/BumperState` without the rosaria package: the class genpy makes from the message's text.

A subscriber built against RosAria accepts a publisher only if type and md5 match. ROS's md5 of a
message is that of its text with comments dropped and each field of a message type written as that
type's md5 (so `Header header` counts as `2176decaecbce78abc3b96ef049fabed header`); genpy computes it
the same way from the text below, and the result is checked against the md5 of RosAria's generated code.
"""

from __future__ import annotations

from typing import Any

BUMPER_STATE_TYPE = "rosaria/BumperState"
BUMPER_STATE_TEXT = "Header header\nbool[] front_bumpers\nbool[] rear_bumpers\n"  # RosAria's msg/BumperState.msg
BUMPER_STATE_MD5 = "f81947761ff7e166a3bbaf937b9869b5"  # RosAria's generated rosaria/BumperState

_generated: Any = None


def bumper_state_class() -> Any:
    """RosAria's own class where the rosaria package is installed, else one made now (once a process)."""
    global _generated
    try:
        from rosaria.msg import BumperState

        return BumperState
    except ImportError:
        pass
    if _generated is None:
        import genpy.dynamic
        from std_msgs.msg import Header

        full = f"{BUMPER_STATE_TEXT}\n{'=' * 80}\nMSG: std_msgs/Header\n{Header._full_text}"
        cls = genpy.dynamic.generate_dynamic(BUMPER_STATE_TYPE, full)[BUMPER_STATE_TYPE]
        if cls._md5sum != BUMPER_STATE_MD5:  # a ROS whose Header differs: RosAria's subscribers would refuse it
            raise RuntimeError(f"{BUMPER_STATE_TYPE} made here has md5 {cls._md5sum}, RosAria's is {BUMPER_STATE_MD5}")
        _generated = cls
    return _generated
