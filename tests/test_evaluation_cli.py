"""The evaluate / render / demo commands on the real CMU data (one short clip) and their option parsing."""

from __future__ import annotations

import json

import imageio.v2 as imageio
import pytest

from jlm_env.cli import build_parser, main
from jlm_env.evaluation import cli as ecli
from jlm_env.evaluation.results import RunConfigMismatch


def test_commands_registered():
    parser = build_parser()
    args = parser.parse_args(
        [
            "evaluate",
            "--tracker",
            "tpose",
            "--tracker",
            "jlm",
            "--weights",
            "jlm=a.pt",
            "--mode",
            "streaming",
            "--no-physics",
            "--clips",
            "01_05",
            "02_05",
        ]
    )
    assert args.tracker == ["tpose", "jlm"] and args.mode == "streaming" and args.no_physics
    assert args.func is ecli._cmd_evaluate and args.clips == ["01_05", "02_05"]
    assert parser.parse_args(["demo"]).func is ecli._cmd_demo
    assert parser.parse_args(["render", "09_10", "--gif"]).gif
    with pytest.raises(SystemExit):
        parser.parse_args(["evaluate", "--tracker", "tpose", "--mode", "offline"])


def test_weights_option():
    assert ecli._weights(["jlm=w/j.pt", "avatarposer=a=b.pt"]) == {"jlm": "w/j.pt", "avatarposer": "a=b.pt"}
    with pytest.raises(Exception, match="NAME=PATH"):
        ecli._weights(["jlm"])


def test_missing_weights_fail_unless_skipped(tmp_path, capsys):
    with pytest.raises(FileNotFoundError):
        ecli.build_trackers(
            ["avatarposer"], {"avatarposer": str(tmp_path / "none.pt")}, "cpu", skip_missing=False
        )
    trackers, skipped = ecli.build_trackers(
        ["tpose", "avatarposer"], {"avatarposer": str(tmp_path / "none.pt")}, "cpu", skip_missing=True
    )
    assert "warning: skipping tracker 'avatarposer'" in capsys.readouterr().err
    assert list(trackers) == ["tpose"] and "avatarposer" in skipped


def test_tracker_fingerprint_follows_the_weight_file(tmp_path):
    import torch

    from jlm_env.trackers import make_tracker
    from policies.registration import build_model, save_weights

    torch.manual_seed(0)
    w = save_weights(tmp_path / "w.pt", build_model("avatarposer", num_layers=1), "avatarposer")
    first = make_tracker("avatarposer", weights=w).fingerprint
    save_weights(w, build_model("avatarposer", num_layers=1), "avatarposer", note="other weights")
    assert (
        first.startswith("avatarposer@sha256:")
        and make_tracker("avatarposer", weights=w).fingerprint != first
    )
    assert make_tracker("tpose").fingerprint == "tpose"


def test_bf16_runs_learned_trackers_in_bf16_and_keeps_their_results_apart(shared_data, tmp_path):
    assert build_parser().parse_args(["evaluate", "--tracker", "jlm", "--bf16"]).bf16
    trackers, _ = ecli.build_trackers(["tpose", "avatarposer"], {}, "cpu", skip_missing=False, bf16=True)
    assert trackers["avatarposer"].bf16 and not trackers["tpose"].bf16
    assert trackers["avatarposer"].fingerprint.endswith("+bf16") and trackers["tpose"].fingerprint == "tpose"
    docs = {}
    for bf16 in (False, True):  # the same folder: the bf16 run must not reuse the fp32 clip results
        req = ecli.EvaluationRequest(
            trackers=["avatarposer"],
            out=tmp_path / "run",
            clips=["09_10"],
            max_frames=60,
            videos=0,
            physics=False,
            bf16=bf16,
            progress=False,
        )
        docs[bf16] = ecli.run_evaluation(req).doc
    fp32, bf = docs[False]["trackers"]["avatarposer"]["MPJPE"], docs[True]["trackers"]["avatarposer"]["MPJPE"]
    assert docs[True]["precision"] == "bf16" and docs[False]["precision"] == "fp32"
    assert fp32 != bf and bf == pytest.approx(fp32, abs=0.5)  # cm: bf16 changes the figure a little


def test_select_clips(synthetic_clip):
    other = synthetic_clip.with_(clip_id="b")
    assert [len(c) for c in ecli.select_clips([synthetic_clip, other], ["b"], 30)] == [30]
    with pytest.raises(ValueError, match="not in this split"):
        ecli.select_clips([synthetic_clip], ["zz"], None)


def test_evaluate_command_end_to_end(shared_data, tmp_path, capsys):
    out = tmp_path / "run"
    argv = [
        "evaluate",
        "--tracker",
        "tpose",
        "--clips",
        "01_05",
        "--max-frames",
        "90",
        "--videos",
        "1",
        "--out",
        str(out),
        "--quiet",
    ]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert "| tpose |" in printed and "| ground truth |" in printed and "report.html" in printed
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["protocol"] == "cmu-sample" and doc["mode"] == "batched" and doc["frames"] == 89
    row, gt = doc["trackers"]["tpose"], doc["ground_truth"]
    assert row["MPJPE"] > 5 and gt["MPJPE"] == 0 and gt["Jitter"] > 0
    assert {"Penetration", "ContactF1", "Residual%BW"} <= set(row) and doc["units"]["Penetration"] == "cm"
    assert (out / "clips" / "tpose" / "01_05.json").exists() and (out / "per_clip.csv").exists()
    mp4, source = out / "videos" / "01_05_tpose.mp4", out / "videos" / "01_05_tpose.source"
    assert mp4.stat().st_size > 0 and source.read_text() == "tpose" and (out / "report.html").exists()
    # Videos are reused for the same tracker fingerprint and rendered again for another (retrained weights).
    mp4.write_bytes(b"")
    assert main(argv) == 0 and mp4.stat().st_size == 0
    source.write_text("tpose@sha256:older-weights")
    assert main(argv) == 0 and mp4.stat().st_size > 0 and source.read_text() == "tpose"
    # Resuming with another mode in the same folder is refused rather than mixing numbers: one line, status 2.
    capsys.readouterr()
    assert main(argv[:-1] + ["--quiet", "--mode", "streaming"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("jlm-env evaluate: error: ") and "holds a different evaluation" in err
    with pytest.raises(RunConfigMismatch):
        main(["--debug", *argv[:-1], "--quiet", "--mode", "streaming"])  # --debug: the exception itself


def test_streaming_and_batched_runs_agree_on_cmu(shared_data, tmp_path):
    docs = {}
    for mode in ("batched", "streaming"):
        req = ecli.EvaluationRequest(
            trackers=["tpose"],
            out=tmp_path / mode,
            mode=mode,
            clips=["09_10"],
            max_frames=60,
            videos=0,
            progress=False,
        )
        docs[mode] = ecli.run_evaluation(req).doc
    b, s = docs["batched"]["trackers"]["tpose"], docs["streaming"]["trackers"]["tpose"]
    assert set(b) == set(s) and "Penetration" in b
    for key in b:
        assert s[key] == pytest.approx(b[key], rel=1e-5, abs=1e-6), key


def test_render_command(shared_data, tmp_path, capsys):
    out = tmp_path / "r.mp4"
    assert (
        main(
            [
                "render",
                "09_10",
                "--tracker",
                "tpose",
                "--max-frames",
                "40",
                "--out",
                str(out),
                "--gif",
                "--quiet",
            ]
        )
        == 0
    )
    frames = imageio.mimread(out, format="FFMPEG")
    assert len(frames) == 13 and frames[0].shape == (320, 640, 3)  # 39 frames at 60 fps -> 20 fps
    assert out.with_suffix(".gif").stat().st_size > 0 and str(out) in capsys.readouterr().out
