"""Robots and robot logs to timestamped ``gripper2base`` poses.

- :mod:`robot.track`: ``PoseTrack``, interpolation with span and gap checks.
- :mod:`robot.replay`: ``read_robot_csv`` for a session's ``robot.csv``.
- :mod:`robot.base`: ``RobotSample``, the ``RobotSource`` interface, ``EndOfStream``, ``MotionDetector``.
- :mod:`robot.ur`: Universal Robots over RTDE (``ur_rtde`` in a child process).
- :mod:`robot.serial_source`: pose lines over a serial port (``pyserial``).
- :mod:`robot.sim_source`: a ``robot.csv`` replayed in real time.
- :mod:`robot.sources`: ``open_source(url)`` for ``ur://``, ``serial://``, ``sim://``, on top of the three.
- :mod:`robot.rtde_server`: an RTDE controller emulator (``handeye robot-sim``).
"""
