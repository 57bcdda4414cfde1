"""I/O: run.toml, raw-format readers, vehicle files, the stage store, results.json."""
