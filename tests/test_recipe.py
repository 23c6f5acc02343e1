"""The released AvatarJLM recipe step by step (docs/protocol.md), each on a small fixture where it differs
from ours, against hand-computed expectations."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from jlm_env.cli import main
from jlm_env.data.contacts import contact_labels, estimate_floor, floor_median
from jlm_env.data.dataset import import_folder, load_split
from jlm_env.data.importers import ImportOptions
from jlm_env.pipeline import place_poses
from jlm_env.pose import pose_to_rotations, rotations_to_pose
from jlm_env.recipe import OURS, RELEASED, Recipe, recipe_for
from jlm_env.rotations import axis_angle_to_matrix, rot6d_to_matrix, rot6d_to_matrix_released, rot_z
from jlm_env.signals import block_major_to_joint_major, expand_to_full
from jlm_env.skeleton import NUM_JOINTS, TOES, Skeleton
from jlm_env.trackers import make_tracker
from policies.jlm import REGISTRATION as JLM
from policies.jlm import released_fk_rotation
from policies.registration import load_tracker, save_weights
from tests.test_data_amass import write_body_model

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:.*no body model given")


# ---------------------------------------------------------------------------------------------- recipe


def test_paper_protocols_default_to_the_released_recipe_and_each_field_overrides() -> None:
    assert recipe_for(paper=True) == RELEASED and recipe_for(paper=False) == OURS
    assert RELEASED == Recipe("stride", 11, "released", "released", "paper")
    mixed = recipe_for(paper=True, rotation_reading="gram-schmidt", contacts=None)
    assert mixed.rotation_reading == "gram-schmidt" and mixed.contacts == "released"
    assert "differs from the released recipe in: rotation_reading" in mixed.describe()
    assert RELEASED.describe().startswith("released AvatarJLM recipe")
    # On motion that is not AMASS bodies the body field does not apply and is not shown.
    assert "body" in OURS.describe() and "body" not in OURS.describe(body=False)
    assert RELEASED.with_(body="true-shape").describe(body=False).startswith("released AvatarJLM recipe")
    with pytest.raises(ValueError, match="contacts must be one of ours, released"):
        Recipe(contacts="theirs")
    with pytest.raises(ValueError, match="min_frames"):
        Recipe(min_frames=1)


# --------------------------------------------------------------------------------- 1. reading a pose


def test_released_reading_by_hand() -> None:
    # c1 = x, c2 = (0.5, 1, 0): raw matrix [[1, .5, 0], [0, 1, 0], [0, 0, 1]]; the trace case gives
    # q ~ (4, 0, 0, -0.5), a turn of 2 atan2(-0.5, 4) about z. Gram-Schmidt makes c2 the y axis: the identity.
    d6 = np.array([1.0, 0.0, 0.0, 0.5, 1.0, 0.0])
    np.testing.assert_allclose(
        rot6d_to_matrix_released(d6), rot_z(np.degrees(2 * np.arctan2(-0.5, 4.0))), atol=1e-12
    )
    np.testing.assert_allclose(rot6d_to_matrix(d6), np.eye(3), atol=1e-12)
    # A proper rotation reads the same both ways.
    R = axis_angle_to_matrix(np.random.default_rng(0).normal(size=(50, 3)))
    d6 = np.concatenate([R[..., 0], R[..., 1]], -1)
    np.testing.assert_allclose(rot6d_to_matrix_released(d6), R, atol=1e-9)


def test_released_reading_matches_the_torch_one_of_jlm_paper() -> None:
    d6 = np.random.default_rng(1).normal(size=(500, 6))
    ours = rot6d_to_matrix_released(d6)
    theirs = released_fk_rotation(torch.from_numpy(d6)).numpy()
    np.testing.assert_allclose(ours, theirs, atol=1e-9)


def test_the_reading_moves_placed_positions() -> None:
    rng = np.random.default_rng(2)
    local = axis_angle_to_matrix(rng.normal(0, 0.3, (20, NUM_JOINTS, 3)))
    noisy = rotations_to_pose(local) + rng.normal(0, 0.05, (20, 132)).astype(np.float32)
    offsets = Skeleton.smpl("male").offsets
    head = np.zeros((20, 3))
    gs = place_poses(noisy, head, offsets, reading="gram-schmidt")
    rel = place_poses(noisy, head, offsets, reading="released")
    gap = np.linalg.norm(gs.joint_positions - rel.joint_positions, axis=-1)
    assert 0.005 < gap.mean() < 0.2  # centimetres apart for 6D noise of 0.05
    np.testing.assert_allclose(rel.local_rotations, pose_to_rotations(noisy, reading="released"))
    with pytest.raises(ValueError, match="rotation reading"):
        pose_to_rotations(noisy, reading="raw")


# --------------------------------------------------------------------------------- 2. floor, contacts


def _toes(heights: np.ndarray, x_steps: np.ndarray) -> np.ndarray:
    """(T, 22, 3) positions whose toes (and every joint) are at ``heights``, moving ``x_steps`` per frame."""
    pos = np.zeros((len(heights), NUM_JOINTS, 3))
    pos[:, :, 0] = np.cumsum(x_steps)[:, None]
    pos[:, :, 2] = np.asarray(heights)[:, None]
    return pos


def test_floor_released_takes_the_lowest_median_noise_included() -> None:
    # Three resting places: 6 frames at 10 cm, 2 at 2 cm, 2 at 4 cm, jumping between them; both toes.
    # Backward differences: still toe heights [.10 x 12, .02 x 2, .04 x 2]: one DBSCAN cluster (eps 5 mm,
    # 3 samples), at 10 cm. Forward ones (the last frame repeats the one before): [.10 x 10, .02 x 2,
    # .04 x 4]: clusters at 4 and 10 cm, noise {.02, .02}; the lowest median over all labels is the noise's.
    heights = np.array([0.10] * 6 + [0.02] * 2 + [0.04] * 2)
    steps = np.array([0.0] * 6 + [5.0, 0.0, 5.0, 0.0])
    pos = _toes(heights, steps)
    assert floor_median(pos, recipe="ours") == pytest.approx(0.10)  # the lowest cluster
    assert floor_median(pos, recipe="released") == pytest.approx(0.02)
    assert estimate_floor(pos, recipe="released") == pytest.approx(0.01)  # less the 1 cm offset


def test_floor_without_a_still_toe_frame() -> None:
    pos = _toes(np.linspace(0.3, 0.5, 12), np.full(12, 0.1))
    assert estimate_floor(pos, recipe="released") == pytest.approx(-0.01)  # 0.0, less the 1 cm offset
    assert estimate_floor(pos, recipe="ours") == pytest.approx(0.3 - 0.01)  # the lowest toe, less 1 cm


def test_contact_differences_forward_and_heights_above_the_raw_median() -> None:
    # A foot moving 1 cm per frame for three frames, then still. Backward differences label frame 3 still
    # (its move came before it); forward ones label frame 2 still (the move after it is 0).
    steps = np.array([0.0, 0.01, 0.01, 0.0, 0.0, 0.0])
    pos = _toes(np.full(6, 0.075), steps)
    floor = 0.0  # stored floor; the raw median is 1 cm above it
    ours, released = contact_labels(pos, floor, recipe="ours"), contact_labels(pos, floor, recipe="released")
    # ankles (columns 0, 1): 7.5 cm above the stored floor (< 8) but 6.5 above the median; toes never (> 4)
    assert ours[:, 0].tolist() == [False, False, False, True, True, True]
    assert released[:, 0].tolist() == [False, False, True, True, True, True]
    assert not ours[:, 2:].any() and not released[:, 2:].any()
    high = _toes(np.full(6, 0.085), np.zeros(6))  # 8.5 cm above the floor, 7.5 above the median
    assert not contact_labels(high, floor, recipe="ours")[:, 0].any()
    assert contact_labels(high, floor, recipe="released")[:, 0].all()
    assert TOES == (10, 11)


# --------------------------------------------------------------------------------- 3. preparation


def _amass_file(path: Path, frames: int, fps: float) -> Path:
    rng = np.random.default_rng(frames)
    t = np.arange(frames) / fps
    poses = 0.1 * np.sin(t[:, None] * rng.uniform(1, 3, 156))
    poses[:, :3] = [np.pi / 2, 0.0, 0.0]
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(
        path,
        poses=poses,
        trans=np.stack([0.3 * t, 0 * t, 0.9 + 0 * t], -1),
        betas=np.zeros(16),
        gender=np.array("male"),
        mocap_framerate=np.array(fps),
    )
    return path


def test_paper_preparation_strides_and_skips_short_sequences(tmp_path: Path) -> None:
    src = tmp_path / "amass"
    _amass_file(src / "KIT" / "a_poses.npz", 100, 100.0)  # stride round(100/60) = 2: 50 frames, labelled 60
    _amass_file(src / "KIT" / "b_poses.npz", 20, 100.0)  # 10 frames after the stride: skipped (<= 10)
    options = ImportOptions.from_recipe(RELEASED)
    report = import_folder(src, tmp_path / "out", workers=1, progress=False, options=options)
    assert report.imported == ["KIT__a_poses"] and report.too_short == ["KIT__b_poses"] and report.ok
    again = import_folder(src, tmp_path / "out", workers=1, progress=False, options=options)
    assert again.skipped == ["KIT__a_poses"] and again.too_short == ["KIT__b_poses"]  # not converted again
    index = json.loads((tmp_path / "out" / "index.json").read_text())
    assert index["clips"]["KIT__a_poses"]["frames"] == 50 and index["clips"]["KIT__a_poses"]["fps"] == 60.0
    assert "KIT__b_poses" in index["too_short"] and "KIT__b_poses" not in index["clips"]
    ours = import_folder(src, tmp_path / "ours", workers=1, progress=False, options=ImportOptions())
    assert sorted(ours.imported) == ["KIT__a_poses", "KIT__b_poses"]  # slerp, nothing skipped


def test_data_import_paper_mode_implies_the_released_preparation(tmp_path: Path) -> None:
    src = tmp_path / "amass"
    _amass_file(src / "KIT" / "b_poses.npz", 20, 100.0)
    assert (
        main(["data", "import", str(src), "--out", str(tmp_path / "p"), "--paper-mode", "--no-progress"]) == 0
    )
    options = json.loads((tmp_path / "p" / "index.json").read_text())["options"]
    assert (options["resample"], options["min_frames"], options["contacts"]) == ("stride", 11, "released")
    assert options["paper_mode"]


# --------------------------------------------------------------------------------- 4. jlm:paper skeleton


def _scaled_body_models(folder: Path, scale: float) -> Path:
    """Body models whose joints are the table's scaled by ``scale`` (so that they differ from it)."""
    for gender, seed in (("male", 1), ("female", 2), ("neutral", 3)):
        (folder / gender).mkdir(parents=True)
        path = write_body_model(folder / gender / "model.npz", seed)
        z = dict(np.load(path))
        z["v_template"] = z["v_template"] * scale  # joints (J_regressor @ v_template) scale with it
        np.savez(path, **z)
    return folder


def test_jlm_fk_runs_on_a_given_skeleton() -> None:
    torch.manual_seed(0)
    model = JLM.build_model(
        "paper", static_dim=32, regressor_dim=32, token_dim=16, nhead=2, ff_dim=16, num_blocks=1, head_dim=32
    ).eval()
    x = torch.from_numpy(np.random.default_rng(3).normal(0, 0.3, (1, 5, 54)).astype(np.float32))
    table = model(x)["stage1_positions"]
    model.set_fk_offsets(Skeleton.smpl("male").offsets * 1.25)
    scaled = model(x)["stage1_positions"]
    assert not torch.allclose(table, scaled)
    with pytest.raises(ValueError, match="22, 3"):
        model.set_fk_offsets(np.zeros((21, 3)))


def test_evaluate_amass_with_body_models_runs_jlm_fk_on_them_and_records_the_recipe(
    tmp_path: Path, monkeypatch
) -> None:
    monkeypatch.setenv("JLM_ENV_CACHE", str(tmp_path / "cache"))
    root, splits = tmp_path / "amass", tmp_path / "splits"
    for subset in ("CMU", "BioMotionLab_NTroje", "MPI_HDM05"):
        _amass_file(root / subset / "s" / "m_poses.npz", 120, 120.0)
        (splits / subset).mkdir(parents=True)
        (splits / subset / "test_split.txt").write_text(f"{subset}/s/m_poses.npz\n")
        (splits / subset / "train_split.txt").write_text("")
    models = _scaled_body_models(tmp_path / "models", 1.1)
    torch.manual_seed(0)
    tiny = JLM.build_model(
        "paper", static_dim=32, regressor_dim=32, token_dim=16, nhead=2, ff_dim=16, num_blocks=1, head_dim=32
    )
    weights = save_weights(tmp_path / "tiny.pt", tiny, "jlm:paper")
    args = ["evaluate", "--tracker", "jlm:paper", "--tracker", "tpose", "--weights", f"jlm:paper={weights}"]
    args += ["--protocol", "amass-p1", "--data-dir", str(root), "--splits-dir", str(splits)]
    args += [
        "--body-model",
        str(models),
        "--out",
        str(tmp_path / "run"),
        "--no-physics",
        "--videos",
        "0",
        "--quiet",
    ]
    assert main(args) == 0
    doc = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert doc["recipe"] == {
        "resample": "stride",
        "min_frames": 11,
        "contacts": "released",
        "rotation_reading": "released",
        "body": "paper",
    }
    assert doc["fk_skeletons"] == {
        "jlm:paper": "each clip's skeleton, from the body-model files",
        "tpose": "its own",
    }
    summary = (tmp_path / "run" / "summary.md").read_text()
    assert "Recipe: released AvatarJLM recipe (resample stride, min frames 11" in summary
    # The clips' skeleton is the scaled male body model's (paper mode), not the table's.
    clip = load_split(
        "amass-p1", "test", data_dir=root, splits_dir=splits, body_model=str(models), progress=False
    )[0]
    np.testing.assert_allclose(
        clip.offsets[1:], Skeleton.smpl("male").offsets[1:] * 1.1, rtol=1e-6, atol=1e-9
    )
    # Overridden steps are recorded as such.
    args[args.index("--out") + 1] = str(tmp_path / "gs")
    assert main([*args, "--rotation-reading", "gram-schmidt"]) == 0
    doc = json.loads((tmp_path / "gs" / "metrics.json").read_text())
    assert doc["recipe"]["rotation_reading"] == "gram-schmidt" and doc["recipe"]["contacts"] == "released"


# --------------------------------------------------------------------------------- 5. checkpoints


def test_released_checkpoints_bare_or_under_params_load_strictly(tmp_path: Path) -> None:
    torch.manual_seed(0)
    model = JLM.build_model("paper")
    state = model.state_dict()
    torch.save(state, tmp_path / "bare.pth")
    torch.save({"params": state}, tmp_path / "params.pth")
    x = np.random.default_rng(4).normal(0, 0.3, (3, 54)).astype(np.float32)
    expected = JLM.tracker_for(model.eval(), "jlm:paper").predict(x)
    for name in ("bare.pth", "params.pth"):
        tracker = load_tracker(tmp_path / name)
        assert tracker.name == "jlm:paper"
        np.testing.assert_allclose(tracker.predict(x), expected, atol=1e-6)
    np.testing.assert_allclose(
        make_tracker("jlm:paper", weights=tmp_path / "bare.pth").predict(x), expected, atol=1e-6
    )
    broken = {k: v for k, v in state.items() if not k.startswith("motion_net.param_regressor")}
    torch.save(broken, tmp_path / "broken.pth")
    with pytest.raises(ValueError, match="state dict does not match AvatarJLM.*missing"):
        load_tracker(tmp_path / "broken.pth")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "other.pth")
    with pytest.raises(ValueError, match="missing key"):
        load_tracker(tmp_path / "other.pth")


# --------------------------------------------------------------------------------- 7. stored 396 rows


def test_stored_block_major_rows_convert_to_the_network_layout() -> None:
    rng = np.random.default_rng(5)
    joint_major = rng.normal(size=(4, NUM_JOINTS, 18))
    stored = np.concatenate(
        [joint_major[..., a:b].reshape(4, -1) for a, b in ((0, 6), (6, 12), (12, 15), (15, 18))], -1
    )
    np.testing.assert_array_equal(block_major_to_joint_major(stored), joint_major.reshape(4, -1))
    # The tracked joints of a converted row are where expand_to_full puts the 54 numbers.
    s54 = rng.normal(size=54)
    row = expand_to_full(s54).reshape(NUM_JOINTS, 18)
    again = np.concatenate([row[:, a:b].reshape(-1) for a, b in ((0, 6), (6, 12), (12, 15), (15, 18))])
    np.testing.assert_array_equal(block_major_to_joint_major(again), expand_to_full(s54))
