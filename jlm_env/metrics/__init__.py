"""Metrics: pure functions shared by the environment and the evaluation harness."""

from jlm_env.metrics.kinematic import UNITS, kinematic_metrics, mean_over_sequences
from jlm_env.metrics.physical import UNITS as PHYSICAL_UNITS
from jlm_env.metrics.physical import physical_metrics
from jlm_env.metrics.robustness import UNITS as ROBUSTNESS_UNITS
from jlm_env.metrics.robustness import robustness_metrics

__all__ = [
    "PHYSICAL_UNITS",
    "ROBUSTNESS_UNITS",
    "UNITS",
    "kinematic_metrics",
    "mean_over_sequences",
    "physical_metrics",
    "robustness_metrics",
]
