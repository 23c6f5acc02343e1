"""Metrics: pure functions shared by the environment and the evaluation harness."""

from jlm_env.metrics.kinematic import UNITS, kinematic_metrics, mean_over_sequences

__all__ = ["UNITS", "kinematic_metrics", "mean_over_sequences"]
