# No callbacks at all (no checkpoints, no test on best): for throughput measurements.
