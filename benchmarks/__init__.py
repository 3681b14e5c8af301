"""Benchmarks of gcg-nav: env throughput now; planner latency and algorithm comparisons later."""
