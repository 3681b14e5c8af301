"""Benchmarks of gcg-nav: env throughput, planner latency, GCG learning, and gcg-bench."""
