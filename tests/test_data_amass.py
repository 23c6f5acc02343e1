"""AMASS importer on synthetic files with the real keys and shapes, and a synthetic body model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jlm_env.data.amass import BodyModel, find_body_model, import_amass
from jlm_env.data.retarget import MotionImportError
from jlm_env.rotations import axis_angle_to_matrix
from jlm_env.skeleton import PARENTS, Skeleton

V, NJ = 60, 52  # vertices, SMPL+H joints


def write_body_model(path: Path, seed: int) -> Path:
    """A small SMPL+H-like model: the real keys, shapes (V, 3), (V, 3, 16), (52, V), (2, 52)."""
    rng = np.random.default_rng(seed)
    rest = Skeleton.smpl("male" if seed == 1 else "female").rest_positions()
    J = np.concatenate([rest, rest[[20] * 15 + [21] * 15] + 0.05], axis=0)  # (52, 3) target joints
    # Vertices: each joint owns a cluster; J_regressor averages its cluster, so J_regressor @ v_template = J.
    owner = np.arange(V) % NJ
    v = J[owner] + rng.normal(0, 0.01, (V, 3))
    reg = np.zeros((NJ, V))
    reg[owner, np.arange(V)] = 1.0
    reg /= reg.sum(axis=1, keepdims=True)
    v -= (reg @ v - J)[owner]  # exact joint positions at zero betas
    kintree = np.stack([np.array(list(PARENTS) + [20] * 15 + [21] * 15), np.arange(NJ)]).astype(np.int64)
    kintree[0, 0] = 4294967295  # as in the released files
    np.savez(
        path,
        v_template=v,
        shapedirs=rng.normal(0, 0.01, (V, 3, 16)),
        J_regressor=reg,
        kintree_table=kintree,
        f=np.zeros((10, 3), dtype=np.int64),
        weights=np.zeros((V, NJ)),
    )
    return path


@pytest.fixture
def models(tmp_path: Path) -> Path:
    for gender, seed in (("male", 1), ("female", 2), ("neutral", 3)):
        (tmp_path / "smplh" / gender).mkdir(parents=True)
        write_body_model(tmp_path / "smplh" / gender / "model.npz", seed)
    return tmp_path / "smplh"


def motion(T: int = 30, seed: int = 0) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "poses": rng.normal(0, 0.3, (T, 156)),
        "trans": rng.normal(0, 0.5, (T, 3)),
        "betas": rng.normal(0, 1, 16),
        "gender": np.array("female"),
        "mocap_framerate": np.array(120.0),
        "dmpls": np.zeros((T, 8)),
    }


def save(tmp_path: Path, data: dict, name: str = "run_poses.npz") -> Path:
    path = tmp_path / name
    np.savez(path, **data)
    return path


def smpl_joints(aa: np.ndarray, trans: np.ndarray, J: np.ndarray) -> np.ndarray:
    """SMPL's own posing of rest joints J (22, 3): 4x4 chain as in smplx.lbs.batch_rigid_transform."""
    R = axis_angle_to_matrix(aa)  # (T, 22, 3, 3)
    T = R.shape[0]
    rel = J.copy()
    rel[1:] -= J[list(PARENTS[1:])]
    mats = np.zeros((T, 22, 4, 4))
    mats[..., :3, :3], mats[..., :3, 3], mats[..., 3, 3] = R, rel, 1.0
    chain = [mats[:, 0]]
    for j in range(1, 22):
        chain.append(chain[PARENTS[j]] @ mats[:, j])
    return np.stack([c[:, :3, 3] for c in chain], axis=1) + trans[:, None]


def test_smplh_true_shape_matches_smpl_posing(tmp_path: Path, models: Path) -> None:
    data = motion()
    clip = import_amass(save(tmp_path, data), body_model=models)
    model = BodyModel.load(models / "female" / "model.npz")
    J = model.rest_joints(data["betas"])[:22]
    aa = data["poses"][:, :66].reshape(-1, 22, 3)
    np.testing.assert_allclose(clip.joint_positions, smpl_joints(aa, data["trans"], J), atol=1e-10)
    np.testing.assert_allclose(clip.root_translation, data["trans"] + J[0], atol=1e-12)
    assert clip.fps == 120.0 and clip.metadata["gender"] == "female" and not clip.metadata["paper_mode"]
    assert clip.clip_id == "run_poses"


def test_paper_mode_is_male_zero_betas(tmp_path: Path, models: Path) -> None:
    data = motion()
    clip = import_amass(save(tmp_path, data), body_model=models, paper_mode=True)
    J = BodyModel.load(models / "male" / "model.npz").rest_joints(None)[:22]
    np.testing.assert_allclose(clip.offsets[1:], (J[1:] - J[list(PARENTS[1:])]), atol=1e-12)
    true = import_amass(save(tmp_path, data), body_model=models)
    assert np.abs(clip.offsets - true.offsets).max() > 1e-3  # the two modes really differ


def test_smplx_variants_and_bytes_gender(tmp_path: Path, models: Path) -> None:
    base = motion(T=12, seed=1)
    x = {
        "poses": np.concatenate([base["poses"][:, :66], np.zeros((12, 99))], 1),
        "trans": base["trans"],
        "betas": base["betas"][:10],
        "gender": np.array(b"male"),
        "mocap_frame_rate": np.array(60.0),
    }
    a = import_amass(save(tmp_path, x, "x.npz"), body_model=models)
    split = {
        "root_orient": base["poses"][:, :3],
        "pose_body": base["poses"][:, 3:66],
        "trans": base["trans"],
        "betas": base["betas"][:10],
        "gender": np.array("male"),
        "mocap_frame_rate": np.array(60.0),
    }
    b = import_amass(save(tmp_path, split, "y.npz"), body_model=models)
    assert a.fps == 60.0 and a.metadata["gender"] == "male"
    np.testing.assert_allclose(a.local_rotations, b.local_rotations)
    np.testing.assert_allclose(a.joint_positions, b.joint_positions)


def test_no_body_model_warns_and_uses_table(tmp_path: Path) -> None:
    with pytest.warns(UserWarning, match="no body model"):
        clip = import_amass(save(tmp_path, motion()))
    np.testing.assert_allclose(clip.offsets, Skeleton.smpl("female").offsets)
    with pytest.warns(UserWarning):
        paper = import_amass(save(tmp_path, motion()), paper_mode=True)
    np.testing.assert_allclose(paper.offsets, Skeleton.smpl("male").offsets)


def _drop(d: dict, key: str) -> dict:
    return {k: v for k, v in d.items() if k != key}


@pytest.mark.parametrize(
    "edit, message",
    [
        (lambda d: _drop(d, "trans"), r"no key 'trans'"),
        (lambda d: _drop(d, "mocap_framerate"), r"no frame rate"),
        (lambda d: _drop(d, "poses"), r"needs key 'poses' or keys 'root_orient' \+ 'pose_body'"),
        (lambda d: {**d, "poses": d["poses"][:, :100]}, r"key 'poses' has shape \(30, 100\)"),
        (lambda d: {**d, "trans": d["trans"][:-1]}, r"key 'trans' has shape \(29, 3\), expected \(30, 3\)"),
        (
            lambda d: {**d, "poses": np.where(np.arange(30)[:, None] == 7, np.nan, d["poses"])},
            r"'poses' has NaN/inf at frame 7",
        ),
        (
            lambda d: {**d, "trans": np.where(np.arange(30)[:, None] == 3, np.inf, d["trans"])},
            r"'trans' has NaN/inf at frame 3",
        ),
        (lambda d: {**d, "poses": d["poses"][:0], "trans": d["trans"][:0]}, r"zero frames"),
        (lambda d: {**d, "gender": np.array("robot")}, r"key 'gender' is 'robot'"),
        (lambda d: {**d, "mocap_framerate": np.array(0.0)}, r"must be a positive frame rate"),
    ],
)
def test_bad_amass_files_name_file_and_key(tmp_path: Path, edit, message: str) -> None:
    path = save(tmp_path, edit(motion()))
    with pytest.raises(MotionImportError, match=message) as info:
        import_amass(path, body_model=None)
    assert str(path) in str(info.value)


def test_bad_body_model_and_corrupt_file(tmp_path: Path, models: Path) -> None:
    good = dict(np.load(models / "male" / "model.npz"))
    bad = tmp_path / "bad"
    (bad / "female").mkdir(parents=True)
    np.savez(bad / "female" / "model.npz", **_drop(good, "shapedirs"))
    with pytest.raises(MotionImportError, match=r"lacks key\(s\) \['shapedirs'\]"):
        import_amass(save(tmp_path, motion()), body_model=bad)
    np.savez(bad / "female" / "model.npz", **{**good, "J_regressor": good["J_regressor"][:, :10]})
    with pytest.raises(MotionImportError, match=r"key 'J_regressor' has shape \(52, 10\)"):
        import_amass(save(tmp_path, motion()), body_model=bad)
    with pytest.raises(FileNotFoundError, match="no male body model"):
        find_body_model(bad, "male")
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 not really a zip")
    with pytest.raises(MotionImportError, match=r"junk.npz: cannot read"):
        import_amass(junk)
