"""Performance benchmarks: each prints figures, nothing passes or fails.

Run from the repository root with `python -m benchmarks.<name>` (for example
`.venv/bin/python -m benchmarks.bench_parse`). tests/test_benchmarks.py runs bench_scale and
bench_stream on their smallest inputs. Speed is measured here, never in timed tests.
"""
