"""Validation against known truth: estimator benchmarks (thesis Tables 3.5, 3.6, 3.11, Fig 3.7)."""
