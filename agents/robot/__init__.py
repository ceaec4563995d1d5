"""The robot agent: one process per robot, its parts (inbox, leader-tree repair, control
loop), its roles, repair rules, timing and injected link, and its own entry point.

May import: ``agents.core``, ``agents.scenario``, ``agents.bases``, ``cluster``, ``transport``.
"""
