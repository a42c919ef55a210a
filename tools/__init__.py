"""Operator tools: the ttbot command, benchmarks, calibration, plots."""
