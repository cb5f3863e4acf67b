"""Benchmarks of the planner (not tests: run ``python bench/bench_planner.py``)."""
