"""``jlm-env data import`` and ``jlm-env data info``."""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import Counter
from pathlib import Path

from jlm_env.data.dataset import DatasetIndex, ImportOptions, import_folder, sanity_figures
from jlm_env.data.floor import FLOOR_MODES
from jlm_env.data.resample import MODES
from jlm_env.data.retarget import FOOT_MODES, SOURCE_FPS_RANGE
from jlm_env.recipe import CONTACT_RECIPES, recipe_for
from jlm_env.skeleton import GENDERS


def _positive_float(text: str) -> float:
    """A finite number > 0 (argparse type: NaN, inf, 0 and negatives are refused with the value)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not (math.isfinite(value) and value > 0):
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return value


def _rate(text: str) -> float:
    """A frame rate within SOURCE_FPS_RANGE (argparse type)."""
    value = _positive_float(text)
    lo, hi = SOURCE_FPS_RANGE
    if not lo <= value <= hi:
        raise argparse.ArgumentTypeError(f"must be {lo:g} to {hi:g} frames per second, got {text!r}")
    return value


def _whole(text: str, least: int) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < least:
        raise argparse.ArgumentTypeError(f"must be at least {least}, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    return _whole(text, 1)


def _min_frames(text: str) -> int:
    return _whole(text, 2)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``data import`` and ``data info``."""
    data = subparsers.add_parser(
        "data",
        help="import motion files (BVH, ASF/AMC, AMASS) and inspect converted folders",
        description="Convert motion-capture files to SMPL-22 clips and inspect them.",
    )
    sub = data.add_subparsers(dest="data_command", metavar="ACTION", required=True)

    imp = sub.add_parser(
        "import",
        help="convert every .bvh/.amc/.npz under SRC to DIR/<clip_id>.npz",
        description="Convert every .bvh, .amc (with its .asf) and AMASS .npz under SRC to SMPL-22 clips "
        "at FPS, with floor height and foot contacts, written to DIR/<clip_id>.npz and indexed in "
        "DIR/index.json. "
        "Resumable: clips whose source is unchanged are skipped. Bad files are listed at the end; the rest "
        "is kept.",
    )
    imp.add_argument("src", type=Path, metavar="SRC", help="folder of motion files (searched recursively)")
    imp.add_argument("--out", type=Path, required=True, metavar="DIR", help="output folder")
    imp.add_argument("--fps", type=_rate, default=60.0, help="target frame rate (default: %(default)s)")
    imp.add_argument(
        "--workers",
        type=_positive_int,
        default=2,
        help="parallel processes, 1 = no pool (default: %(default)s)",
    )
    imp.add_argument(
        "--resample",
        choices=MODES,
        default=None,
        help="slerp: real resampling; stride: keep every round(fps/FPS)-th frame, as the references do "
        "(default: slerp; stride with --paper-mode)",
    )
    imp.add_argument(
        "--contacts",
        choices=CONTACT_RECIPES,
        default=None,
        help="floor and contact-label rule (docs/protocol.md; default: ours; released with --paper-mode)",
    )
    imp.add_argument(
        "--min-frames",
        type=_min_frames,
        default=None,
        metavar="N",
        help="skip files of fewer than N frames after resampling (default: 2; 11 with --paper-mode)",
    )
    imp.add_argument(
        "--joint-map",
        type=Path,
        metavar="F",
        default=None,
        help='JSON {"smpl_joint": "source_joint", ...} (optional "scale": metres per unit) for '
        "non-CMU BVH/ASF skeletons; default: the built-in CMU maps",
    )
    imp.add_argument(
        "--scale",
        type=_positive_float,
        default=None,
        help="metres per BVH/ASF unit (default: cgspeed 0.056444 for BVH, 0.0254 / units.length for ASF)",
    )
    imp.add_argument(
        "--gender",
        choices=GENDERS,
        default="neutral",
        help="target SMPL skeleton for BVH/ASF input (default: %(default)s)",
    )
    imp.add_argument(
        "--feet",
        choices=FOOT_MODES,
        default="sole",
        help="BVH/ASF ankles and toes: sole (the SMPL soles lie as the source soles do), shin, or bone "
        "(only the ankle -> toe line, the rule before v2) (default: %(default)s)",
    )
    imp.add_argument(
        "--floor",
        choices=FLOOR_MODES,
        default="plane",
        help="how clips are put on their floor (our contact rule): plane (a tilted floor levelled, the "
        "floor under the planted SMPL soles, toes that would go through it turned onto it) or height (one "
        "height 1 cm below the planted toe joints, the rule before v3) (default: %(default)s)",
    )
    imp.add_argument(
        "--asf-spine3",
        choices=("lowerneck", "thorax"),
        default="lowerneck",
        help="ASF bone that drives SMPL Spine3 (default: %(default)s)",
    )
    imp.add_argument(
        "--amc-fps",
        type=_rate,
        default=120.0,
        help="frame rate of AMC files, which store none (default: %(default)s)",
    )
    imp.add_argument(
        "--body-model",
        type=Path,
        metavar="DIR",
        default=None,
        help="AMASS body models (<gender>/model.npz or SMPLH_<GENDER>.npz); default: the mean-shape "
        "table skeleton, with a warning",
    )
    imp.add_argument(
        "--paper-mode",
        action="store_true",
        help="the released AvatarJLM preparation: AMASS on the male model with zero betas, stride "
        "resampling, files of <= 10 frames skipped, the released contact rule (each can be overridden)",
    )
    imp.add_argument(
        "--credit",
        default=None,
        metavar="TEXT",
        help="the acknowledgement or licence line this data needs (e.g. a CC BY-SA attribution); recorded "
        "in every clip and shown in reports (default: the CMU acknowledgement for CMU folders, AMASS's for "
        "AMASS files, else 'source not recorded')",
    )
    imp.add_argument("--no-progress", action="store_true", help="no progress bar")
    imp.set_defaults(func=_import)

    info = sub.add_parser(
        "info",
        help="clips, frames, minutes, frame rates and sources of a converted folder",
        description="Summarise a folder written by 'jlm-env data import'.",
    )
    info.add_argument("dir", type=Path, metavar="DIR", help="converted folder (holds index.json)")
    info.add_argument(
        "--stats",
        action="store_true",
        help="also the sanity figures: median head height, 95th-pct head/wrist speeds of 07_01, 09_01",
    )
    info.add_argument("--json", action="store_true", help="print JSON")
    info.set_defaults(func=_info)


def _import(args: argparse.Namespace) -> int:
    recipe = recipe_for(
        args.paper_mode, resample=args.resample, contacts=args.contacts, min_frames=args.min_frames
    )
    options = ImportOptions.from_recipe(
        recipe,
        fps=args.fps,
        gender=args.gender,
        joint_map=str(args.joint_map) if args.joint_map else None,
        scale=args.scale,
        asf_spine3=args.asf_spine3,
        feet=args.feet,
        floor=args.floor,
        credit=args.credit,
        amc_fps=args.amc_fps,
        body_model=str(args.body_model) if args.body_model else None,
    )
    try:
        report = import_folder(
            args.src, args.out, workers=args.workers, progress=not args.no_progress, options=options
        )
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(
            f"interrupted: the clips finished so far are kept and indexed in {args.out / 'index.json'}; "
            "run the same command again to convert the rest",
            file=sys.stderr,
        )
        return 130
    print(report.summary())
    return 0 if report.ok else 1


def _info(args: argparse.Namespace) -> int:
    try:
        index = DatasetIndex.load(args.dir)
    except (FileNotFoundError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    clips = index.clips.values()
    summary = {
        "dir": str(index.root),
        "clips": len(index.clips),
        "frames": index.total_frames,
        "minutes": round(sum(c["frames"] / c["fps"] for c in clips) / 60.0, 2),
        "fps": dict(Counter(f"{c['fps']:g}" for c in clips)),
        "formats": dict(Counter(str(c.get("format")) for c in clips)),
        "skeletons": dict(Counter(str(c.get("skeleton")) for c in clips)),
        "sources": sorted({str(Path(c["source"]).parent) for c in clips}),
        "options": index.options,
    }
    if args.stats:
        summary["stats"] = sanity_figures(index, progress=not args.json)
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        stats = summary.pop("stats", {})
        for k, v in {**summary, **stats}.items():
            print(f"{k:>34}: {v}")
    return 0
