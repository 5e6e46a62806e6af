"""Performance benchmarks: each prints figures, nothing passes or fails.

Run from the repository root with `python -m benchmarks.<name>` (for example
`.venv/bin/python -m benchmarks.bench_parse`). tests/test_benchmarks.py runs bench_scale,
bench_stream, bench_cg and bench_insitu on their smallest inputs (bench_parse has none: its dumps
are sized for timing). Speed is measured here, never in timed tests.
"""
