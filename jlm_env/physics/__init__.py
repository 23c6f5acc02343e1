"""MuJoCo physics: the SMPL humanoid model, kinematic replay against the floor, and the root residual."""

from jlm_env.physics.replay import FOOT_GEOMS, FrameResult, Replayer, ReplayResult, default_model_path
from jlm_env.physics.residual import ResidualResult, ResidualSolver

__all__ = [
    "FOOT_GEOMS",
    "FrameResult",
    "ReplayResult",
    "Replayer",
    "ResidualResult",
    "ResidualSolver",
    "default_model_path",
]
