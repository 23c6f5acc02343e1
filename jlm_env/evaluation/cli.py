"""``jlm-env evaluate``, ``jlm-env render`` and ``jlm-env demo``.

:func:`run_evaluation` is the whole job behind ``evaluate`` and ``demo`` (the benchmark calls it too):
load the split, build the trackers, score every clip (resumable), aggregate, plot, render the worst clips
and write the report.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import subprocess
import sys
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from jlm_env.io_utils import atomic_write_text
from jlm_env.motion import MotionClip
from jlm_env.provenance import DataProvenance
from jlm_env.recipe import CONTACT_RECIPES, OURS, RESAMPLE_MODES, ROTATION_READINGS, Recipe, recipe_for
from jlm_env.trackers import Tracker, demo_trackers, make_tracker


@dataclass
class EvaluationRequest:
    """What to evaluate and where to write it (the ``evaluate`` options)."""

    trackers: Sequence[str | Tracker]  # specs for make_tracker, or tracker objects
    out: Path
    protocol: str = "cmu-sample"
    split: str = "test"
    mode: str = "batched"
    weights: dict[str, str] = field(default_factory=dict)
    clips: Sequence[str] | None = None
    max_frames: int | None = None
    physics: bool = True
    joint_sets: str = "jlm"
    videos: int = 3
    skip_missing_weights: bool = False  # demo: warn and go on without a learned tracker that has no weights
    data_dir: str | None = None
    split_file: str | None = None  # folder:DIR protocols: the test clip ids (the rest are train)
    splits_dir: str | None = None  # AMASS protocols: folder of the split lists
    body_model: str | None = None  # AMASS: folder of SMPL-H/SMPL-X body-model .npz files
    # Overrides of the protocol's recipe (None: the protocol's default; jlm_env.recipe, docs/protocol.md).
    resample: str | None = None
    min_frames: int | None = None
    contacts: str | None = None
    rotation_reading: str | None = None
    body: str | None = None  # AMASS: "paper" (male, zero betas, the default) or "true-shape"
    device: str = "cpu"
    bf16: bool = False  # trackers that support it (the learned ones) run under bf16 autocast
    progress: bool = True
    # Parallel scoring (jlm_env.evaluation.parallel, docs/parallel.md): workers 1 with "process" is serial.
    workers: int = 1  # 0: one per CPU
    backend: str = "process"  # or "ray"
    ray_address: str | None = None  # --backend ray: a running cluster (else a local one is started)


@dataclass
class EvaluationOutcome:
    doc: dict[str, Any]
    root: Path
    report: Path
    skipped: dict[str, str]  # tracker -> why it was left out
    seconds: float


def git_commit() -> str:
    try:
        out = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            cwd=Path(__file__).resolve().parent,
        )
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return out.stdout.strip() or "unknown"


def select_clips(
    clips: Sequence[MotionClip], ids: Sequence[str] | None, max_frames: int | None
) -> list[MotionClip]:
    """The clips named in ``ids`` (all if None), each cut to its first ``max_frames`` frames."""
    chosen = list(clips)
    if ids:
        by_id = {c.clip_id: c for c in clips}
        unknown = [i for i in ids if i not in by_id]
        if unknown:
            raise ValueError(f"clip(s) {unknown} are not in this split; it has {sorted(by_id)}")
        chosen = [by_id[i] for i in ids]
    if max_frames is not None:
        if max_frames < 5:
            raise ValueError(
                f"--max-frames must be at least 5 (jitter needs 4 scored frames), got {max_frames}"
            )
        chosen = [c[:max_frames] for c in chosen]
    return chosen


def build_trackers(
    specs: Sequence[str | Tracker],
    weights: dict[str, str],
    device: str,
    skip_missing: bool,
    bf16: bool = False,
) -> tuple[dict[str, Tracker], dict[str, str]]:
    """name -> tracker, and name -> reason for the ones skipped (missing weights, only if ``skip_missing``).
    Specs are built by :func:`jlm_env.trackers.make_tracker` (``bf16``: in bf16 where a tracker supports
    it); Tracker objects are used as they are, under their ``name``."""
    named = [s for s in specs if isinstance(s, str)]
    unknown = set(weights) - set(named)
    if unknown:
        raise ValueError(f"--weights names tracker(s) {sorted(unknown)} that are not evaluated ({named})")
    trackers: dict[str, Tracker] = {}
    skipped: dict[str, str] = {}
    for spec in dict.fromkeys(specs):
        if isinstance(spec, Tracker):
            trackers[spec.name] = spec
            continue
        try:
            trackers[spec] = make_tracker(spec, weights=weights.get(spec), device=device, bf16=bf16)
        except FileNotFoundError as err:
            if not skip_missing:
                raise
            skipped[spec] = str(err)
            print(f"warning: skipping tracker {spec!r}: {err}", file=sys.stderr)
    return trackers, skipped


def render_worst(
    root: Path,
    trackers: dict[str, Any],
    clips: Sequence[MotionClip],
    doc: dict[str, Any],
    evaluations: dict[str, list[Any]],
    k: int,
    progress: bool,
) -> list[Any]:
    """MP4 + GIF of the ``k`` clips where the best tracker (by MPJPE) does worst. Existing files are kept
    when the ``.source`` file beside them names the same tracker fingerprint (the same weights), else they
    are rendered again, so that a retrained tracker's videos are not stale."""
    from tqdm.auto import tqdm

    from jlm_env import pipeline
    from jlm_env.evaluation import harness, video
    from jlm_env.evaluation.report import ClipVideo
    from jlm_env.evaluation.results import best_tracker, safe_name

    best = best_tracker(doc)
    if k <= 0 or best is None:
        return []
    worst = sorted(evaluations[best], key=lambda ev: -ev.metrics["MPJPE"])[:k]
    by_id = {c.clip_id: c for c in clips}
    out = []
    for ev in tqdm(worst, desc="videos", unit="clip", disable=not progress):
        clip = by_id[ev.clip_id]
        stem = f"videos/{safe_name(ev.clip_id)}_{safe_name(best)}"
        mp4, gif, source = root / f"{stem}.mp4", root / f"{stem}.gif", root / f"{stem}.source"
        made_by = ev.fingerprint or best
        if not (mp4.exists() and gif.exists() and source.exists() and source.read_text() == made_by):
            motion, _ = harness.tracker_motion(trackers[best], clip, "batched")
            video.render_comparison(
                pipeline.target_frames(clip),
                motion,
                pipeline.floor_of(clip),
                clip.fps,
                mp4,
                gif,
                title=clip.clip_id,
                pred_name=best,
            )
            atomic_write_text(source, made_by)
        out.append(ClipVideo(ev.clip_id, best, f"{stem}.mp4", f"{stem}.gif", ev.metrics["MPJPE"]))
    return out


def request_recipe(req: EvaluationRequest) -> Recipe:
    """The protocol's default recipe with the request's overrides (:func:`jlm_env.recipe.recipe_for`). A
    ``folder:DIR`` was prepared when it was imported: only the reading of poses can still be chosen."""
    from jlm_env.data.dataset import FOLDER_PREFIX
    from jlm_env.data.protocols import get_protocol

    if req.protocol.startswith(FOLDER_PREFIX):
        fixed = {
            "resample": req.resample,
            "min_frames": req.min_frames,
            "contacts": req.contacts,
            "body": req.body,
        }
        given = [f"--{k.replace('_', '-')}" for k, v in fixed.items() if v is not None]
        if given:
            raise ValueError(
                f"{', '.join(given)}: a folder's clips were prepared when it was imported; re-import it "
                "with those options (jlm-env data import --help)"
            )
        return OURS.with_(rotation_reading=req.rotation_reading)
    paper = get_protocol(req.protocol, req.splits_dir).paper
    return recipe_for(
        paper,
        resample=req.resample,
        min_frames=req.min_frames,
        contacts=req.contacts,
        rotation_reading=req.rotation_reading,
        body=req.body,
    )


def run_evaluation(req: EvaluationRequest) -> EvaluationOutcome:
    """The ``evaluate`` job: see the module docstring. Everything the request names (protocol, recipe,
    trackers, weights, clips) is checked before anything is written, and the run folder is held for this
    evaluation alone (:meth:`RunFolder.lock`)."""
    import time

    from jlm_env.data.dataset import load_split
    from jlm_env.evaluation import harness, parallel
    from jlm_env.evaluation.results import RunFolder

    parallel.check_backend(req.backend, req.workers, req.ray_address)
    if req.mode not in harness.MODES:
        raise ValueError(f"--mode must be one of {harness.MODES}, got {req.mode!r}")
    if req.max_frames is not None and req.max_frames < 5:
        raise ValueError(
            f"--max-frames must be at least 5 (jitter needs 4 scored frames), got {req.max_frames}"
        )
    t0 = time.perf_counter()
    recipe = request_recipe(req)
    trackers, skipped = build_trackers(
        req.trackers, req.weights, req.device, req.skip_missing_weights, req.bf16
    )
    if not trackers:
        raise ValueError(f"no tracker to evaluate ({'; '.join(skipped.values())})")
    clips = load_split(
        req.protocol,
        req.split,
        data_dir=req.data_dir,
        progress=req.progress,
        splits_dir=req.splits_dir,
        body_model=req.body_model,
        recipe=recipe,
        split_file=req.split_file,
    )
    if req.protocol.startswith("folder:"):
        recipe = clips.recipe.with_(rotation_reading=recipe.rotation_reading)  # as the folder was imported
    provenance = DataProvenance.of(req.protocol, clips, clips.import_options)
    skipped_short = list(clips.skipped_short)
    clips = select_clips(clips, req.clips, req.max_frames)
    run = RunFolder(Path(req.out))
    with run.lock():
        run.check_config(
            {
                "protocol": req.protocol,
                "split": req.split,
                "mode": req.mode,
                "physics": req.physics,
                "joint_sets": req.joint_sets,
                "max_frames": req.max_frames,
                "trackers": list(trackers),
                "clips": list(req.clips) if req.clips else None,
                "recipe": asdict(recipe),
                "body_model": req.body_model,
            }
        )
        return _evaluate(req, run, recipe, trackers, skipped, clips, skipped_short, provenance, t0)


def _evaluate(
    req: EvaluationRequest,
    run: Any,
    recipe: Recipe,
    trackers: dict[str, Tracker],
    skipped: dict[str, str],
    clips: list[MotionClip],
    skipped_short: list[str],
    provenance: DataProvenance,
    t0: float,
) -> EvaluationOutcome:
    """Score, aggregate, render and report a checked request (:func:`run_evaluation`)."""
    import time

    from jlm_env.evaluation import harness, parallel
    from jlm_env.evaluation.report import write_report
    from jlm_env.evaluation.results import metrics_document

    root = run.root
    physics = harness.PhysicsJudge() if req.physics else None
    prints = {name: tracker.fingerprint for name, tracker in trackers.items()}
    sources = {(s if isinstance(s, str) else s.name): s for s in req.trackers}
    setup = parallel.TrackerSetup(
        {name: sources[name] for name in trackers}, dict(req.weights), req.device, req.bf16
    )
    evaluations = harness.evaluate_clips(
        run,
        trackers,
        clips,
        mode=req.mode,
        physics=physics,
        joint_sets=req.joint_sets,
        progress=req.progress,
        fingerprints=prints,
        reading=recipe.rotation_reading,
        clip_skeletons=req.body_model is not None,
        pool=parallel.make_pool(req.backend, req.workers, setup, req.ray_address),
    )
    fk_skeletons = {
        name: "each clip's skeleton, from the body-model files" if clip_fk else "its own"
        for name, clip_fk in harness.fk_skeletons(trackers, req.body_model is not None).items()
    }
    amass = any("body_model" in clip.metadata for clip in clips)  # the body field applies to AMASS only
    notes = [f"Recipe: {recipe.describe(body=amass)}."]
    if skipped_short:
        notes.append(f"{len(skipped_short)} clip(s) with fewer than {recipe.min_frames} frames were skipped.")
    notes += [
        f"Tracker {name} ran its stage-1 FK on {how}."
        for name, how in fk_skeletons.items()
        if how != "its own"
    ]
    notes += [f"Tracker {name} was skipped: {why}" for name, why in skipped.items()]
    if not req.physics:
        notes.append("Physics replay was off (--no-physics): no physical metrics.")
    if req.max_frames:
        notes.append(f"Each clip was cut to its first {req.max_frames} frames (--max-frames).")
    if req.bf16:
        in_bf16 = [name for name, tracker in trackers.items() if tracker.bf16]
        notes.append(
            f"Learned trackers ran under bf16 autocast (--bf16): {', '.join(in_bf16) or 'none'}; "
            "their figures differ slightly from fp32."
        )
    notes.append(f"Upper/lower joint sets: {req.joint_sets}.")
    doc = metrics_document(
        evaluations,
        protocol=req.protocol,
        split=req.split,
        mode=req.mode,
        created=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        git_commit=git_commit(),
        extra={
            "notes": notes,
            "skipped": skipped,
            "recipe": asdict(recipe),
            "skipped_short": skipped_short,
            "fk_skeletons": fk_skeletons,
            "data": asdict(provenance),
            "precision": "bf16" if req.bf16 else "fp32",
            "frames": sum(len(c) - 1 for c in clips),
            "timings_s": {
                n: {k: sum(ev.timings.get(k, 0.0) for ev in evs) for k in ("inference", "physics")}
                for n, evs in evaluations.items()
            },
        },
    )
    run.write_aggregates(doc, evaluations)
    videos = render_worst(root, trackers, clips, doc, evaluations, req.videos, req.progress)
    fps = clips[0].fps if clips else 60.0
    report = write_report(root, doc, evaluations, videos, fps)
    return EvaluationOutcome(doc, root, report, skipped, time.perf_counter() - t0)


# ------------------------------------------------------------------------------------------ parsers


def _weights(items: Sequence[str]) -> dict[str, str]:
    out = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise argparse.ArgumentTypeError(f"--weights takes NAME=PATH, got {item!r}")
        out[name] = path
    return out


def _print_outcome(out: EvaluationOutcome) -> None:
    print((out.root / "summary.md").read_text())
    print(f"report: {out.report.resolve()}")
    print(f"({out.seconds:.0f} s)")


def _cmd_evaluate(args: argparse.Namespace) -> int:
    req = EvaluationRequest(
        trackers=args.tracker,
        out=Path(args.out or f"results/{args.protocol}-{args.split}-{args.mode}"),
        protocol=args.protocol,
        split=args.split,
        mode=args.mode,
        weights=_weights(args.weights),
        clips=args.clips,
        max_frames=args.max_frames,
        physics=not args.no_physics,
        joint_sets=args.joint_sets,
        videos=args.videos,
        data_dir=args.data_dir,
        splits_dir=args.splits_dir,
        split_file=args.split_file,
        body_model=args.body_model,
        body="true-shape" if args.true_shape else None,
        resample=args.resample,
        min_frames=args.min_frames,
        contacts=args.contacts,
        rotation_reading=args.rotation_reading,
        device=args.device,
        bf16=args.bf16,
        progress=not args.quiet,
        workers=args.workers,
        backend=args.backend,
        ray_address=args.ray_address,
    )
    _print_outcome(run_evaluation(req))
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    req = EvaluationRequest(
        trackers=demo_trackers(),
        out=Path(args.out),
        videos=args.videos,
        skip_missing_weights=True,
        data_dir=args.data_dir,
        progress=not args.quiet,
    )
    _print_outcome(run_evaluation(req))
    return 0


def _find_clip(protocol: str, clip_id: str, data_dir: str | None, progress: bool) -> MotionClip:
    from jlm_env.data.dataset import load_split

    for split in ("test", "train"):
        for clip in load_split(protocol, split, data_dir=data_dir, progress=progress):
            if clip.clip_id == clip_id:
                return clip
    raise ValueError(f"clip {clip_id!r} is in neither split of protocol {protocol!r}")


def _cmd_render(args: argparse.Namespace) -> int:
    from jlm_env import pipeline
    from jlm_env.evaluation import harness, video
    from jlm_env.evaluation.results import safe_name

    clip = _find_clip(args.protocol, args.clip, args.data_dir, not args.quiet)
    if args.max_frames:
        clip = clip[: args.max_frames]
    tracker = make_tracker(args.tracker, weights=args.weights, device=args.device)
    motion, _ = harness.tracker_motion(tracker, clip, "batched")
    mp4 = Path(args.out or f"results/render/{safe_name(args.clip)}_{safe_name(args.tracker)}.mp4")
    gif = mp4.with_suffix(".gif") if args.gif else None
    gt = pipeline.target_frames(clip)
    paths = video.render_comparison(
        gt,
        motion,
        pipeline.floor_of(clip),
        clip.fps,
        mp4,
        gif,
        max_seconds=args.seconds,
        title=clip.clip_id,
        pred_name=args.tracker,
    )
    for p in paths:
        print(p.resolve())
    return 0


def _cmd_trackers(args: argparse.Namespace) -> int:
    from jlm_env.trackers import find_registration, registered_names

    for name in registered_names():
        try:
            reg = find_registration(name)
        except (ValueError, TypeError) as err:
            print(f"{name:<14} (failed to load: {err})")
            continue
        configs = f" [configurations: {', '.join(reg.configs)}]" if reg.configs else ""
        print(f"{name:<14} {reg.summary}{configs}")
    return 0


def _protocol_help() -> str:
    from jlm_env.data.protocols import available_protocols

    return (
        f"one of {', '.join(available_protocols())}, or folder:DIR for the clips of a folder written by "
        "`jlm-env data import` (default: %(default)s)"
    )


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--data-dir", default=None, help="motion data folder (default: $JLM_ENV_DATA or ../shared/data)"
    )
    p.add_argument("--quiet", action="store_true", help="no progress bars")


def register(subparsers: Any) -> None:
    """Add ``evaluate``, ``render`` and ``demo`` to the ``jlm-env`` command."""
    p = subparsers.add_parser(
        "evaluate",
        help="score trackers on a protocol split (kinematic + physics metrics)",
        description="Run every tracker on every clip of a split, write metrics.json, "
        "per_clip.csv, summary.md and report.html. Finished clips are not redone.",
    )
    p.add_argument(
        "--tracker",
        action="append",
        required=True,
        help="tracker spec (NAME[:CONFIG] of a registered tracker, see `jlm-env trackers`, or "
        "package.module:NAME); repeat",
    )
    p.add_argument("--protocol", default="cmu-sample", metavar="NAME", help=_protocol_help())
    p.add_argument("--split", default="test", choices=("test", "train", "all"), help="default: test")
    p.add_argument(
        "--split-file",
        default=None,
        metavar="F",
        help="folder:DIR protocols: a file of test clip ids, one a line (the rest are train; without it "
        "every 5th clip, sorted by id, is test)",
    )
    p.add_argument(
        "--mode",
        choices=("batched", "streaming"),
        default="batched",
        help="batched: tracker.predict per clip; streaming: tracker.act per frame through the env",
    )
    p.add_argument("--out", default=None, help="run folder (default results/PROTOCOL-SPLIT-MODE)")
    p.add_argument("--weights", action="append", default=[], metavar="NAME=PATH", help="weights of a tracker")
    p.add_argument("--clips", nargs="+", default=None, metavar="ID", help="only these clips")
    p.add_argument(
        "--splits-dir",
        default=None,
        metavar="DIR",
        help="AMASS protocols: folder of <subset>/{train,test}_split.txt "
        "(default ../shared/reference/amass-splits/protocol1)",
    )
    p.add_argument(
        "--body-model",
        default=None,
        metavar="DIR",
        help="AMASS: SMPL-H/SMPL-X body-model .npz files (default: mean-shape skeleton, with a warning)",
    )
    p.add_argument(
        "--true-shape",
        action="store_true",
        help="AMASS: each clip's gender and betas instead of the references' male, zero-betas body",
    )
    recipe = p.add_argument_group(
        "recipe",
        "Where our pipeline and the released AvatarJLM one differ (docs/protocol.md). The paper protocols "
        "(amass-p1, amass-p2-*, amass-p3) default to the released recipe, the others to ours; each option "
        "overrides one step, and metrics.json records the recipe that ran.",
    )
    recipe.add_argument(
        "--rotation-reading",
        choices=ROTATION_READINGS,
        default=None,
        help="how predicted 6D is read for placement and metrics: Gram-Schmidt (ours), or the released "
        "raw matrix -> quaternion -> axis-angle -> Rodrigues",
    )
    recipe.add_argument(
        "--contacts",
        choices=CONTACT_RECIPES,
        default=None,
        help="floor and contact-label rule (forward differences, DBSCAN noise and heights above the raw "
        "median in the released one)",
    )
    recipe.add_argument(
        "--resample",
        choices=RESAMPLE_MODES,
        default=None,
        help="slerp (real resampling, ours) or stride (every round(fps/60)-th frame, labelled 60 fps)",
    )
    recipe.add_argument(
        "--min-frames",
        type=int,
        default=None,
        metavar="N",
        help="skip clips of fewer than N frames after resampling (released 11, ours 2)",
    )
    p.add_argument("--max-frames", type=int, default=None, help="cut each clip to its first N frames")
    p.add_argument(
        "--no-physics", action="store_true", help="skip the MuJoCo replay (kinematic metrics only)"
    )
    p.add_argument(
        "--joint-sets", choices=("jlm", "agrol"), default="jlm", help="upper/lower body joint sets"
    )
    p.add_argument("--videos", type=int, default=3, metavar="K", help="render the K worst clips (0: none)")
    p.add_argument("--device", default="cpu")
    p.add_argument(
        "--bf16",
        action="store_true",
        help="run the learned trackers under bf16 autocast: faster on CPUs with AVX512-BF16 "
        "or AMX and on GPUs; figures differ slightly from the fp32 default",
    )
    par = p.add_argument_group(
        "parallel",
        "Score clips in worker processes, each with one compute thread (docs/parallel.md). The run folder, "
        "its resuming and metrics.json are those of a serial run.",
    )
    par.add_argument(
        "--workers",
        type=int,
        default=1,
        metavar="N",
        help="clips scored at once: N processes, or the CPUs of a local Ray cluster (0: one per CPU; "
        "default 1: serial)",
    )
    par.add_argument(
        "--backend",
        choices=("process", "ray"),
        default="process",
        help="process: this machine's processes; ray: tasks on a Ray cluster (pip install 'jlm-env[ray]')",
    )
    par.add_argument(
        "--ray-address",
        default=None,
        metavar="ADDR",
        help="--backend ray: a running cluster (host:port or auto); without it a local one is started",
    )
    _common(p)
    p.set_defaults(func=_cmd_evaluate)

    p = subparsers.add_parser(
        "render", help="MP4 (and GIF) of a clip: ground truth beside a tracker's prediction"
    )
    p.add_argument("clip", help="clip id, e.g. 09_10")
    p.add_argument("--tracker", default="tpose")
    p.add_argument("--weights", default=None)
    p.add_argument("--protocol", default="cmu-sample", metavar="NAME", help=_protocol_help())
    p.add_argument("--out", default=None, help="FILE.mp4 (default results/render/CLIP_TRACKER.mp4)")
    p.add_argument("--gif", action="store_true", help="also write FILE.gif")
    p.add_argument("--seconds", type=float, default=10.0, help="length: the worst N seconds of the clip")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--device", default="cpu")
    _common(p)
    p.set_defaults(func=_cmd_render)

    p = subparsers.add_parser(
        "trackers",
        help="list the registered trackers (built-in and plugins)",
        description="List every tracker registered through the 'jlm_env.trackers' entry "
        "points, with its configurations; any of them is a --tracker spec, as is "
        "package.module:NAME.",
    )
    p.set_defaults(func=_cmd_trackers)

    p = subparsers.add_parser(
        "demo",
        help="the built-in trackers on cmu-sample test -> results/demo/report.html",
        description="Evaluate the registered trackers marked for the demo (tpose, "
        "avatarposer, agrol-mlp and jlm; a learned tracker whose weights are missing is "
        "skipped with a warning) on the cmu-sample test split.",
    )
    p.add_argument("--out", default="results/demo")
    p.add_argument("--videos", type=int, default=3, metavar="K")
    _common(p)
    p.set_defaults(func=_cmd_demo)


if __name__ == "__main__":
    from jlm_env.cli import main

    sys.exit(main(["evaluate", *sys.argv[1:]]))
