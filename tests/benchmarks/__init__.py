"""Benchmarks: figures printed as ratios against a plain alternative, run by `python -m tests.benchmarks`."""
