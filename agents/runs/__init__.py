"""Everything that owns a file on disk: run folders, recordings, run records, reports,
metrics, lags and plots, and the measurement of a finished drill.

May import: ``agents.core``, ``agents.scenario``, ``cluster``, ``transport``.
"""
