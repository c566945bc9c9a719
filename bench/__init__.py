"""Benchmarks of formation (``python -m bench``)."""
