"""``jlm-env export``: a streaming tracker as an ONNX graph with its per-frame cache as explicit state
(``policies.export_onnx``; docs/live.md, "ONNX"). Registered as the ``export`` entry point of group
``jlm_env.commands``; building the parser imports no torch."""

from __future__ import annotations

import argparse
import json
import sys


def run_export(args: argparse.Namespace) -> int:
    import numpy as np

    from jlm_env.trackers import make_tracker
    from policies.export_onnx import export_onnx, frame_graph_path

    tracker = make_tracker(args.tracker, weights=args.weights)
    out = args.out or f"{args.tracker.replace(':', '-')}.onnx"
    try:
        path = export_onnx(tracker, out, opset=args.opset)
    except ValueError as err:
        print(f"jlm-env export: {err}", file=sys.stderr)
        return 2
    frame = frame_graph_path(path)  # none for a banded jlm (its frames' slots need the frames before)
    report = {
        "tracker": tracker.name,
        "onnx": str(path),
        "frame_graph": str(frame) if frame.is_file() else None,
    }
    report["bytes"] = path.stat().st_size
    if args.check:
        from jlm_env.live.client import load_clip
        from jlm_env.pipeline import clip_signals
        from policies.onnx_tracker import OnnxTracker

        signals = clip_signals(load_clip(args.check, args.protocol, args.data_dir))
        ours = OnnxTracker(path).predict(signals)
        ref = tracker.predict(signals)
        report.update(check_frames=len(signals), max_abs_pose_diff=float(np.abs(ours - ref).max()))
    print(json.dumps(report, indent=1))
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add ``export`` to the ``jlm-env`` command."""
    p = subparsers.add_parser(
        "export",
        help="a streaming tracker as an ONNX graph (its per-frame cache as state inputs/outputs)",
        description="Export the streaming step of a tracker (jlm:small, avatarposer) to ONNX for engines "
        "(Unity Sentis, onnxruntime): observation (1, 54), state, count in; pose (1, 132), next_state, "
        "next_count out (docs/live.md). --check CLIP compares onnxruntime with PyTorch over a clip.",
    )
    p.add_argument("--tracker", default="jlm", help="tracker spec (jlm, jlm:small, avatarposer)")
    p.add_argument("--weights", default=None, help="weight file (default: the shipped one)")
    p.add_argument("--format", default="onnx", choices=["onnx"], help="output format")
    p.add_argument("--out", default="", help="file to write (default TRACKER.onnx)")
    p.add_argument("--opset", type=int, default=18, help="ONNX opset")
    p.add_argument(
        "--check", default="", metavar="CLIP", help="compare with PyTorch over a clip (id or file)"
    )
    p.add_argument("--protocol", default="cmu-sample", help="protocol a --check clip id belongs to")
    p.add_argument("--data-dir", default=None, help="motion data folder (default ../shared/data)")
    p.set_defaults(func=run_export)
