"""Hostile inputs and faults against `jlm-env evaluate` / `render`: one clear line and the right exit status,
never a score of garbage, nothing written before the request is checked, and any imported folder in."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from jlm_env.cli import main
from jlm_env.evaluation.results import RunFolder
from jlm_env.evaluation.video import VideoWriteError, _atomic_video, write_mp4
from jlm_env.io_utils import atomic_write_json
from jlm_env.provenance import CMU_ACKNOWLEDGEMENT
from jlm_env.trackers import Tracker
from policies.registration import build_model, save_weights

EVAL = ["evaluate", "--clips", "09_10", "--max-frames", "40", "--no-physics", "--videos", "0", "--quiet"]


class NaNTracker(Tracker):
    """The rest pose, but NaN from frame 7 on (a broken weight file behaves like this)."""

    name = "nan-tracker"

    def __init__(self) -> None:
        self.t = 0

    def reset(self) -> None:
        self.t = 0

    def act(self, observation: np.ndarray) -> np.ndarray:
        pose = np.tile(np.array([1, 0, 0, 0, 1, 0], np.float32), 22)
        self.t += 1
        return pose * np.nan if self.t > 7 else pose


class RaisingTracker(NaNTracker):
    def act(self, observation: np.ndarray) -> np.ndarray:
        raise RuntimeError("the plugin's own bug")


def _err(capsys: pytest.CaptureFixture) -> str:
    return capsys.readouterr().err


@pytest.mark.parametrize("mode", ["batched", "streaming"])
def test_non_finite_predictions_are_an_error_naming_tracker_clip_and_frame(
    shared_data, tmp_path, capsys, mode
):
    out = tmp_path / mode
    code = main([*EVAL, "--tracker", f"{__name__}:NaNTracker", "--mode", mode, "--out", str(out)])
    err = _err(capsys)
    assert code == 2 and err.count("\n") == 1, err  # one line, no traceback
    assert "nan-tracker" in err and "09_10" in err and "predicted frame 7" in err
    assert not (out / "metrics.json").exists()  # nothing scored


def test_usage_errors_are_one_line_with_status_2(shared_data, tmp_path, capsys):
    cases = {
        "unknown tracker 'nope'": ["--tracker", "nope"],
        "--max-frames must be at least 5": ["--tracker", "tpose", "--max-frames", "3"],
        "unknown protocol 'cmu-smaple'": ["--tracker", "tpose", "--protocol", "cmu-smaple"],
    }
    for expected, extra in cases.items():
        out = tmp_path / "run"
        assert main([*EVAL, *extra, "--out", str(out)]) == 2
        err = _err(capsys)
        assert err.startswith("jlm-env evaluate: error: ") and expected in err and err.count("\n") == 1
        assert not (out / "run.json").exists()  # checked before anything was written
    # The corrected run then works in the same folder.
    assert main([*EVAL, "--tracker", "tpose", "--out", str(tmp_path / "run")]) == 0


@pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is present")
def test_cuda_without_a_cuda_device_says_so(shared_data, tmp_path, capsys):
    assert main([*EVAL, "--tracker", "jlm", "--device", "cuda", "--out", str(tmp_path / "r")]) == 2
    err = _err(capsys)
    assert "sees no CUDA device; use --device cpu" in err and err.count("\n") == 1


def test_a_wrong_state_dict_names_its_file(shared_data, tmp_path, capsys):
    torch.manual_seed(0)
    path = save_weights(tmp_path / "w.pt", build_model("avatarposer", num_layers=1), "avatarposer")
    ck = torch.load(path, weights_only=True)
    ck["state_dict"]["linear_embedding.weight"] = torch.zeros(3, 3)
    torch.save(ck, path)
    assert (
        main(
            [
                *EVAL,
                "--tracker",
                "avatarposer",
                "--weights",
                f"avatarposer={path}",
                "--out",
                str(tmp_path / "r"),
            ]
        )
        == 2
    )
    err = _err(capsys)
    assert str(path) in err and "linear_embedding.weight" in err


def test_a_raising_plugin_is_one_line_and_debug_shows_the_traceback(shared_data, tmp_path, capsys):
    argv = [
        *EVAL,
        "--tracker",
        f"{__name__}:RaisingTracker",
        "--mode",
        "streaming",
        "--out",
        str(tmp_path / "r"),
    ]
    assert main(argv) == 1
    err = _err(capsys)
    assert "RuntimeError: the plugin's own bug" in err and "--debug" in err and "Traceback" not in err
    with pytest.raises(RuntimeError, match="own bug"):
        main(["--debug", *argv])


def test_two_evaluations_cannot_write_one_folder_at_once(shared_data, tmp_path, capsys):
    out = tmp_path / "run"
    with RunFolder(out).lock():
        assert main([*EVAL, "--tracker", "tpose", "--out", str(out)]) == 1
    assert "in use by another evaluation" in _err(capsys)
    assert main([*EVAL, "--tracker", "tpose", "--out", str(out)]) == 0  # free again


def test_metrics_files_are_standard_json(tmp_path):
    atomic_write_json(tmp_path / "m.json", {"a": float("nan"), "b": [1.0, float("inf")], "c": {"d": 2.0}})
    text = (tmp_path / "m.json").read_text()
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard {c}")) == {
        "a": None,
        "b": [1.0, None],
        "c": {"d": 2.0},
    }


def test_a_video_that_is_not_written_whole_is_not_kept(tmp_path):
    frames = [np.full((32, 32, 3), k * 20, np.uint8) for k in range(5)]
    path = write_mp4(tmp_path / "v.mp4", frames, 10.0)
    before = path.read_bytes()

    def short_write(tmp: Path) -> int:  # what a full disk does: fewer frames than were sent
        write_mp4(tmp, frames[:2], 10.0)
        return len(frames)

    with pytest.raises(VideoWriteError, match="2 of 5 frames"):
        _atomic_video(path, short_write)
    assert path.read_bytes() == before  # the previous video stays
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")]  # no partial file left


def _imported(tmp_path: Path, shared_data: Path, folder: str, extra: list[str]) -> Path:
    src = tmp_path / folder
    src.mkdir()
    for trial in ("01_05", "02_05", "09_10"):
        (src / f"{trial}.bvh").symlink_to(shared_data / "cmu-bvh" / f"{trial}.bvh")
    out = tmp_path / f"{folder}-clips"
    assert (
        main(["data", "import", str(src), "--out", str(out), "--workers", "1", "--no-progress", *extra]) == 0
    )
    return out


def test_an_imported_folder_evaluates_with_its_provenance(shared_data, tmp_path, capsys):
    clips = _imported(tmp_path, shared_data, "cmu-bvh", [])
    (tmp_path / "test.txt").write_text("09_10  # the one test clip\n")
    argv = [
        "evaluate",
        "--tracker",
        "tpose",
        "--protocol",
        f"folder:{clips}",
        "--split-file",
        str(tmp_path / "test.txt"),
    ]
    assert main([*argv, "--no-physics", "--videos", "0", "--quiet", "--out", str(tmp_path / "run")]) == 0
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["data"]["source"] == f"folder:{clips}" and doc["data"]["clips"] == 1
    assert len(doc["data"]["content_sha256"]) == 16 and doc["data"]["import_options"]["feet"] == "sole"
    assert doc["data"]["credits"] == [CMU_ACKNOWLEDGEMENT]  # a CMU folder: the CMU line
    summary = (tmp_path / "run" / "summary.md").read_text()
    assert f"Data: folder:{clips}, 1 clips" in summary and CMU_ACKNOWLEDGEMENT in summary
    assert main([*argv, "--contacts", "released", "--out", str(tmp_path / "r2"), "--quiet"]) == 2
    assert "re-import it" in _err(capsys)


def test_unknown_sources_say_so_and_a_given_credit_is_shown(shared_data, tmp_path):
    unknown = _imported(tmp_path, shared_data, "lab", [])
    credited = _imported(tmp_path, shared_data, "other", ["--credit", "Lab X motion, CC BY-SA 4.0, by Y"])
    for clips, expected in ((unknown, "is not recorded"), (credited, "Lab X motion, CC BY-SA 4.0, by Y")):
        out = tmp_path / f"run-{clips.name}"
        argv = ["evaluate", "--tracker", "tpose", "--protocol", f"folder:{clips}", "--split", "all"]
        assert main([*argv, "--no-physics", "--videos", "0", "--quiet", "--out", str(out)]) == 0
        doc = json.loads((out / "metrics.json").read_text())
        assert doc["data"]["clips"] == 3 and any(expected in line for line in doc["data"]["credits"])
        assert CMU_ACKNOWLEDGEMENT not in (out / "summary.md").read_text()
