"""Everything that owns a file on disk: run folders, recordings, run records, reports,
metrics and plots."""
