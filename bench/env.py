"""SparseBodyTrack-v0 throughput: env steps/s with a constant tracker, rendering off, on one core, against
the raw batched replay path (``Replayer.replay`` frames/s) measured in the same run on the same poses.

Data: the default ``cmu-sample`` test split (or synthetic clips when it is absent). Every clip is played
whole, so the end-of-episode metrics (kinematic + physical) are included in the step rate. The first pass
over the clips works out the ground truth's figures (the process-wide cache of
:mod:`jlm_env.envs.ground_truth` is cleared before each run); the second finds them cached.

One core: the process is pinned to its first CPU (every thread it has shares that one). Each figure is the
best of ``--repeat`` runs (3; other processes share the machine), and the load average before and after
is recorded with them. ``python -m bench env``; ``python -m bench.env --repeat 1`` for a quick run.
"""

from __future__ import annotations

import argparse
import os
import time
from typing import Any

import numpy as np
from tqdm import tqdm

from bench.common import write_result


def _clips() -> tuple[list, str]:
    try:
        from jlm_env.data.dataset import load_split

        return load_split("cmu-sample", "test", progress=False), "cmu-sample/test"
    except FileNotFoundError:
        from jlm_env.motion import MotionClip
        from jlm_env.rotations import Y_UP_TO_Z_UP
        from jlm_env.skeleton import Skeleton

        T = 1000
        local = np.broadcast_to(np.eye(3), (T, 22, 3, 3)).copy()
        local[:, 0] = Y_UP_TO_Z_UP
        trans = np.stack([np.linspace(0, 3, T), np.zeros(T), np.full(T, 0.93)], axis=1)
        clip = MotionClip(60.0, trans, local, Skeleton.smpl().offsets, floor_height=0.0, clip_id="rest")
        return [clip], "synthetic rest pose (no data found)"


def constant_action() -> np.ndarray:
    """The constant tracker: the upright rest pose (root turned Y-up -> Z-up, every joint identity)."""
    from jlm_env.pose import rotations_to_pose
    from jlm_env.rotations import Y_UP_TO_Z_UP

    local = np.broadcast_to(np.eye(3), (22, 3, 3)).copy()
    local[0] = Y_UP_TO_Z_UP
    return rotations_to_pose(local)


def env_rate(clips: list, wrapped: bool, **kwargs: Any) -> dict[str, Any]:
    """Every clip played whole, twice (the second pass finds the ground truth's results cached).

    Returns steps/s over everything (``overall``), over the steps before each episode's last one
    (``per_step``: the O(1) work), the mean cost of the last step (``episode_end_ms``: the episode's
    metrics), the second pass's overall rate, and the first pass's episode records. ``overall_cpu``:
    the first pass's steps per second of this process's CPU time, which other processes on the machine
    disturb less than the wall clock (on an idle machine the two agree: the process has one core).
    ``gt_first_play_ms`` / ``gt_first_play_cpu_ms``: what the first pass costs more than the second per
    clip (wall clock / CPU time), i.e. working out the ground truth's figures once per clip."""
    import gymnasium as gym

    import jlm_env  # noqa: F401
    from jlm_env.envs.ground_truth import clear_cache

    clear_cache()  # the first pass works out the ground truth's figures, as a fresh process would
    env = gym.make("SparseBodyTrack-v0", clips=clips, **kwargs)
    target = env if wrapped else env.unwrapped
    action = constant_action()
    out: dict[str, Any] = {}
    totals: dict[int, tuple[float, float]] = {}
    for rep in (1, 2):
        records, steps, t_steps, t_end, cpu = [], 0, 0.0, 0.0, 0.0
        for clip in tqdm(clips, desc=f"env {kwargs} pass {rep}", leave=False):
            target.reset(seed=0, options={"clip_id": clip.clip_id})
            n = clip.num_frames - 1
            c0, t0 = time.process_time(), time.perf_counter()
            for _ in range(n - 1):
                target.step(action)
            t1 = time.perf_counter()
            _, _, terminated, truncated, info = target.step(action)
            t_end += time.perf_counter() - t1
            cpu += time.process_time() - c0
            t_steps += t1 - t0
            steps += n
            assert truncated and not terminated
            records.append(info["record"])
        totals[rep] = (t_steps + t_end, cpu)
        if rep == 1:
            out.update(
                overall=round(steps / (t_steps + t_end), 1),
                overall_cpu=round(steps / cpu, 1),
                per_step=round((steps - len(clips)) / t_steps, 1),
                episode_end_ms=round(t_end / len(clips) * 1e3, 2),
                steps=steps,
                records=records,
            )
        else:
            out["overall_gt_cached"] = round(steps / (t_steps + t_end), 1)
    out["gt_first_play_ms"] = round((totals[1][0] - totals[2][0]) / len(clips) * 1e3, 2)
    out["gt_first_play_cpu_ms"] = round((totals[1][1] - totals[2][1]) / len(clips) * 1e3, 2)
    env.close()
    return out


def replay_rate(records: list, residual: bool) -> float:
    """Frames/s of ``Replayer.replay`` on the same predicted poses."""
    from jlm_env.physics.replay import Replayer

    replayer = Replayer()
    frames, elapsed = 0, 0.0
    for rec in records:
        replayer.set_offsets(rec.offsets)
        t0 = time.perf_counter()
        replayer.replay(
            rec.pred_root_translation, rec.pred_local_rotations, rec.floor_height, rec.fps, residual=residual
        )
        elapsed += time.perf_counter() - t0
        frames += rec.num_frames
    return frames / elapsed


def best_of(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """The best of each figure over repeated runs (the highest rate, the lowest time), with the first
    run's frame count and records."""
    best: dict[str, Any] = {}
    for key, value in runs[0].items():
        if key in ("steps", "records"):
            best[key] = value
        else:
            best[key] = (min if key.endswith("_ms") else max)(r[key] for r in runs)
    return best


def main(repeat: int = 3) -> None:
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    load_before = [round(x, 2) for x in os.getloadavg()]
    clips, source = _clips()
    results: dict[str, Any] = {
        "data": source,
        "clips": len(clips),
        "cores_used": cores,
        "repeat": repeat,
        "goal_steps_per_s": 5000,
    }
    configs = {
        "physics_residual": (False, {}),
        "physics_no_residual": (False, {"physics_residual": False}),
        "kinematic_only": (False, {"physics": False}),
        "physics_residual_gym_make_wrappers": (True, {}),
    }
    records = None
    for name, (wrapped, kwargs) in configs.items():
        r = best_of([env_rate(clips, wrapped, **kwargs) for _ in range(repeat)])
        records = records or r.pop("records")
        r.pop("records", None)
        results["frames"] = r.pop("steps")
        results[f"env_{name}"] = r
    replay_res = max(replay_rate(records, True) for _ in range(repeat))
    replay_nores = max(replay_rate(records, False) for _ in range(repeat))
    results["replay_frames_per_s_residual"] = round(replay_res, 1)
    results["replay_frames_per_s_no_residual"] = round(replay_nores, 1)
    results["ratio_env_to_replay_residual"] = round(
        results["env_physics_residual"]["overall"] / replay_res, 3
    )
    results["ratio_env_to_replay_no_residual"] = round(
        results["env_physics_no_residual"]["overall"] / replay_nores, 3
    )
    results["load_average_before"] = load_before  # 1, 5, 15 minutes
    results["load_average_after"] = [round(x, 2) for x in os.getloadavg()]
    write_result("env", results)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=3, help="runs per figure, the best kept (default 3)")
    main(ap.parse_args().repeat)
