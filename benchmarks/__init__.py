"""Benchmark and diagnostic scripts: run each as ``python -m benchmarks.NAME`` (README.md here)."""
