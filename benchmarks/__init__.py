"""Benchmarks (speed is measured here, never in tests): `python -m benchmarks.bench_env`."""
