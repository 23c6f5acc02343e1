"""Physics throughput: replay + contact metrics against raw ``mj_kinematics`` + ``mj_collision`` in the
same run (goal >= 25 % of raw), and the root residual (inverse dynamics + NNLS) in frames/s (goal >= 2,000/s,
one core).

Uses a real CMU test clip (``cmu-sample`` test split) when the data is present, else a synthetic walk-like
motion (said in the result). With the data, also writes ``physics_cmu_gt``: the physical metrics of every
CMU test clip's ground truth against itself (the floor a tracker can reach), per clip and their mean."""

from __future__ import annotations

import mujoco
import numpy as np

from bench.common import best_time, write_result
from jlm_env.metrics.physical import physical_metrics
from jlm_env.physics.replay import Replayer
from jlm_env.rotations import Y_UP_TO_Z_UP, axis_angle_to_matrix
from jlm_env.skeleton import NUM_JOINTS

FRAMES = 3000
BENCH_CLIP = "02_10"


def _motion() -> tuple[str, np.ndarray, np.ndarray, np.ndarray, float]:
    """(name, root translation, local rotations, offsets, floor height) of about FRAMES frames."""
    try:
        from jlm_env.data.dataset import load_split

        clips = sorted(load_split("cmu-sample", "test", progress=False, workers=1), key=len, reverse=True)
        # A walk: feet on the floor in every frame, so the residual solves its NNLS on every frame (the
        # costly case); else the longest clip.
        clip = next((c for c in clips if c.clip_id == BENCH_CLIP), clips[0])[:FRAMES]
        return (
            f"cmu {clip.clip_id}",
            clip.root_translation,
            clip.local_rotations,
            clip.offsets,
            clip.floor_height or 0.0,
        )
    except (ImportError, FileNotFoundError) as err:
        print(f"physics bench: no CMU data ({err}); using a synthetic motion")
    t = np.arange(FRAMES) / 60.0
    aa = np.zeros((FRAMES, NUM_JOINTS, 3))
    for j, (amp, ph) in {
        1: (0.4, 0),
        2: (0.4, np.pi),
        4: (0.5, 1),
        5: (0.5, 1 + np.pi),
        16: (0.3, np.pi),
        17: (0.3, 0),
    }.items():
        aa[:, j, 0] = amp * np.sin(2 * np.pi * t + ph)
    local = axis_angle_to_matrix(aa)
    local[:, 0] = Y_UP_TO_Z_UP @ local[:, 0]
    trans = np.stack([1.2 * t, 0 * t, 0.93 + 0.02 * np.sin(4 * np.pi * t)], axis=1)
    return "synthetic", trans, local, Replayer().offsets, 0.0


def ground_truth_report() -> None:
    """Physical metrics of the CMU test clips' ground truth against itself."""
    try:
        from jlm_env.data.dataset import load_split

        clips = load_split("cmu-sample", "test", progress=False, workers=1)
    except (ImportError, FileNotFoundError) as err:
        print(f"physics bench: no CMU data ({err}); ground-truth report skipped")
        return
    from jlm_env.metrics.kinematic import mean_over_sequences

    rep = Replayer()
    rows: dict[str, dict[str, float]] = {}
    for clip in clips:
        rep.set_offsets(clip.offsets)
        res = rep.replay(clip.root_translation, clip.local_rotations, clip.floor_height or 0.0, clip.fps)
        rows[clip.clip_id] = {k: round(v, 3) for k, v in physical_metrics(res, res).items()}
    mean = {k: round(v, 3) for k, v in mean_over_sequences(rows.values()).items()}
    write_result(
        "physics_cmu_gt",
        {
            "clips": len(clips),
            "frames": int(sum(len(c) for c in clips)),
            "mean_over_clips": mean,
            "per_clip": rows,
        },
    )


def main() -> None:
    throughput()
    ground_truth_report()


def throughput() -> None:
    name, trans, rot, offsets, floor = _motion()
    rep = Replayer()
    rep.set_offsets(offsets)
    T = len(trans)
    qpos = rep.qpos_from_pose(trans, rot, floor)
    m, d = rep.model, rep.data

    def raw() -> None:
        for t in range(T):
            d.qpos[:] = qpos[t]
            mujoco.mj_kinematics(m, d)
            mujoco.mj_collision(m, d)

    gt = rep.replay(trans, rot, floor, residual=False)

    def replay_and_metrics() -> None:
        res = rep.replay(trans, rot, floor, residual=False)
        physical_metrics(res, gt)

    t_raw = best_time(raw, repeat=5)
    t_replay = best_time(replay_and_metrics, repeat=5)
    full = rep.replay(trans, rot, floor, residual=True)
    solver = rep.residual_solver
    # Support points as the replay computes them (not timed: part of the replay above).
    xpos, xmat = np.empty((T, len(rep.geom_ids), 3)), np.empty((T, len(rep.geom_ids), 9))
    for t in range(T):
        d.qpos[:] = qpos[t]
        mujoco.mj_kinematics(m, d)
        xpos[t], xmat[t] = d.geom_xpos[rep.geom_ids], d.geom_xmat[rep.geom_ids]
    points = rep.support_points(xpos, xmat)
    t_res = best_time(lambda: solver.solve(qpos, points, 60.0))
    t_wrench = best_time(lambda: solver.root_wrench(qpos, 60.0))
    near = (points[..., 2] < 0.02).any(axis=1).mean()
    write_result(
        "physics",
        {
            "motion": name,
            "frames": T,
            "raw_kinematics_collision_fps": round(T / t_raw),
            "replay_plus_contact_metrics_fps": round(T / t_replay),
            "replay_fraction_of_raw": round(t_raw / t_replay, 3),
            "residual_fps": round(T / t_res),
            "residual_inverse_dynamics_only_fps": round(T / t_wrench),
            "frames_with_support_points": round(float(near), 3),
            "residual_mean_pct_bw": round(float(np.nanmean(full.residual_force) / full.body_weight * 100), 2),
        },
    )


if __name__ == "__main__":
    main()
