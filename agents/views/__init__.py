"""Following a running fleet read-only: the shared watch model and the events it shows, the
read-only session that feeds it, the Foxglove scene, the target finder, ``top`` and the
Foxglove viewer.

May import: ``agents.core``, ``agents.runs``, ``agents.scenario``, ``cluster``, ``transport``.
"""
