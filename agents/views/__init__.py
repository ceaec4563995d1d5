"""Following a running fleet read-only: the shared watch model, Foxglove scene, target,
``top`` and the Foxglove viewer."""
