"""hydrotrack daemon: configuration, control core, experiments, CLI (and, next, the 1 kHz service)."""
