"""Earlier code paths kept as benchmark baselines only (never used by the node)."""
