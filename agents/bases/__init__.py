"""Robot bases an agent drives: the interface, the simulated base, the ROS 2 base and its
stand-in robot.

May import: ``agents.core``, ``agents.scenario``, ``cluster``, ``transport``.
"""
