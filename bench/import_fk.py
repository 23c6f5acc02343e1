"""Import throughput over the 98 CMU BVH trials, and FK + sparse-signal throughput on one core.

Import = parse + retarget + slerp to 60 fps + floor/contacts, one process (source frames/s at 120 fps).
FK + signal = numpy FK of the 60 fps clips in ~2000-frame blocks (numpy FK is much faster in cache) then the
54-number sparse signal; goal >= 100,000 frames/s on one core.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

from bench.common import best_time, write_result  # noqa: E402
from jlm_env.data.bvh import read_bvh  # noqa: E402
from jlm_env.data.dataset import ImportOptions, convert_file  # noqa: E402
from jlm_env.paths import shared_data_dir  # noqa: E402
from jlm_env.signals import sparse_signal  # noqa: E402
from jlm_env.skeleton import forward_kinematics  # noqa: E402

BLOCK = 2000


def fk_and_signal(clips: list) -> int:
    """Sparse signals of every clip, block by block (blocks overlap by one frame for the velocities)."""
    frames = 0
    for c in clips:
        for a in range(0, c.num_frames - 1, BLOCK):
            b = min(c.num_frames, a + BLOCK + 1)
            pos, glob = forward_kinematics(c.local_rotations[a:b], c.root_translation[a:b], c.offsets)
            frames += sparse_signal(glob, pos).shape[0]
    return frames


def main() -> None:
    data = shared_data_dir()
    if data is None:
        raise SystemExit("bench import_fk needs the CMU data (../shared/data or $JLM_ENV_DATA)")
    files = sorted((data / "cmu-bvh").glob("*.bvh"))
    options = ImportOptions()
    t0 = time.perf_counter()
    parse_s = 0.0
    src_frames = 0
    clips = []
    for f in files:
        t = time.perf_counter()
        src_frames += read_bvh(f).num_frames
        parse_s += time.perf_counter() - t
        clips.append(convert_file(f, options))
    import_s = time.perf_counter() - t0 - parse_s  # convert_file parses again: subtract the extra parse
    out_frames = sum(c.num_frames for c in clips)
    fk_s = best_time(lambda: fk_and_signal(clips), repeat=3)
    write_result(
        "import_fk",
        {
            "trials": len(files),
            "source_frames_120fps": src_frames,
            "output_frames_60fps": out_frames,
            "parse_source_frames_per_s": round(src_frames / parse_s),
            "import_source_frames_per_s": round(src_frames / import_s),
            "import_s": round(import_s, 2),
            "fk_signal_frames_per_s": round(fk_and_signal(clips) / fk_s),
            "fk_signal_block": BLOCK,
            "omp_threads": os.environ.get("OMP_NUM_THREADS"),
            "load_average": os.getloadavg()[0],
        },
    )


if __name__ == "__main__":
    main()
