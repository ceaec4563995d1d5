"""What every fleet process shares: the service skeleton, the command pattern and the shared
flags, the ordering rule and the roster of states and liveness that applies it, shape and
trajectory tracking, process handling.

May import: ``agents.scenario``, ``cluster``, ``transport``.
"""
