"""Benchmarks behind ``slim bench NAME --json``: each compares against a baseline in the same run."""
