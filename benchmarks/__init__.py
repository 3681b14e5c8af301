"""Measurement scripts of gcg-nav, run from the checkout (not installed): env throughput,
planner latency and ensemble cost (``python -m benchmarks.env_throughput``). Learning curves
come from gcg-bench (``gcg-bench run``, the :mod:`gcg_bench` package)."""
