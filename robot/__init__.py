"""Robots and robot logs to timestamped ``gripper2base`` poses."""
