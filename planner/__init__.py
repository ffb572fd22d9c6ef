"""GP-HT planner: the algorithm (GP, hot-region map, circles, relocation, sharing,
metrics), the per-vehicle planner process that drives it, the `gpht` CLI and logging."""
