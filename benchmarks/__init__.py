"""Benchmarks of symheli (not tests: no timing assertions)."""
