"""Simulated sensors for known-answer benchmarks (CPU ray casting; no GL)."""
