"""Write a short MP4 of SparseBodyTrack-v0 from its rgb_array frames.

The predicted body is coloured by per-joint error (grey = right, red = 1 m off) over the translucent
ground-truth ghost. The policy is the ground-truth action, optionally perturbed, so the colours mean
something:

    MUJOCO_GL=egl .venv/bin/python scripts/env_video.py --out runs/env.mp4 --clip 09_10 --seconds 4 \
        --perturb 0.3
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")  # headless default; must be set before MuJoCo is imported

import imageio.v2 as imageio
import numpy as np
from tqdm import tqdm


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("runs/env_video.mp4"))
    parser.add_argument(
        "--clip", default=None, help="clip id of the default data (default: the env's choice)"
    )
    parser.add_argument("--data", default=None, help="data folder (default ../shared/data or $JLM_ENV_DATA)")
    parser.add_argument("--seconds", type=float, default=4.0)
    parser.add_argument("--start", type=int, default=1, help="first clip frame")
    parser.add_argument(
        "--perturb",
        type=float,
        default=0.3,
        help="scale of a smooth random perturbation added to the ground-truth action",
    )
    parser.add_argument("--width", type=int, default=640)
    parser.add_argument("--height", type=int, default=480)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)

    import gymnasium as gym

    import jlm_env  # noqa: F401  (registers the env)

    env = gym.make(
        "SparseBodyTrack-v0",
        data_dir=args.data,
        render_mode="rgb_array",
        width=args.width,
        height=args.height,
        physics=False,
    )
    u = env.unwrapped
    clip = u.clips[0] if args.clip is None else next((c for c in u.clips if c.clip_id == args.clip), None)
    if clip is None:
        print(f"unknown clip {args.clip!r}; have {[c.clip_id for c in u.clips]}", file=sys.stderr)
        return 2
    frames = min(int(args.seconds * u.fps), clip.num_frames - args.start)
    env.reset(
        seed=args.seed, options={"clip_id": clip.clip_id, "start_frame": args.start, "num_frames": frames}
    )
    rng = np.random.default_rng(args.seed)
    direction = rng.normal(size=132)
    writer_path = args.out
    writer_path.parent.mkdir(parents=True, exist_ok=True)
    errors = []
    with imageio.get_writer(writer_path, fps=u.fps, codec="libx264", macro_block_size=8) as writer:
        for k in tqdm(range(frames), desc="render"):
            wobble = args.perturb * np.sin(2 * np.pi * k / u.fps) * direction
            action = np.clip(u.ground_truth_action(exact=True) + wobble, -1, 1).astype(np.float32)
            _, _, terminated, truncated, info = env.step(action)
            errors.append(info["mpjpe"])
            writer.append_data(env.render())
            if terminated or truncated:
                break
    env.close()
    print(
        f"wrote {writer_path} ({len(errors)} frames, clip {clip.clip_id}, "
        f"mean MPJPE {np.mean(errors) * 100:.1f} cm)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
