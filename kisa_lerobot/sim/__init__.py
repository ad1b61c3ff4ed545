"""Simulated benchmarks used to measure KISA and to roll out policies."""
