"""Helpers for running the product in-process: the tests, the benchmarks and the examples use
them (a test helper kept under ``tests/`` would have them reach into the test tree)."""
