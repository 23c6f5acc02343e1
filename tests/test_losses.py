"""Loss terms: zero on the ground truth, positive and differentiable on a wrong prediction."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from policies.augment import AugmentConfig
from policies.data import WindowBatches, WindowConfig
from policies.losses import (
    JLMLossWeights,
    agrol_loss,
    avatarposer_loss,
    foot_contact_loss,
    global_rotation_loss,
    global_rotations,
    head_aligned_positions,
    jlm_loss,
    make_targets,
    penetration_loss,
    pose_to_local,
    random_token_mask,
    root_relative_positions,
    rotation_continuity_loss,
    velocity_loss,
)
from tests.conftest import make_synthetic_clip

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def batch() -> dict[str, torch.Tensor]:
    clips = [make_synthetic_clip(80, seed=s) for s in range(3)]
    ds = WindowBatches(clips, WindowConfig(window=12, batch_size=4, augment=AugmentConfig()), seed=1)
    return ds[0]


def _gt_outputs(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    t = make_targets(batch)
    head_rel = t.positions - t.positions[..., 15:16, :]
    return {"pose": batch["pose"].clone(), "stage1_pose": batch["pose"].clone(), "stage1_positions": head_rel}


def test_head_aligned_gt_reproduces_gt_positions(batch: dict[str, torch.Tensor]) -> None:
    t = make_targets(batch)
    glob = head_aligned_positions(t.root_relative, t.head)
    torch.testing.assert_close(glob, t.positions, atol=1e-4, rtol=0)


def test_all_losses_vanish_on_ground_truth_except_floor_terms(batch: dict[str, torch.Tensor]) -> None:
    t = make_targets(batch)
    out = _gt_outputs(batch)
    _, terms = jlm_loss(out, t)
    for k, v in terms.items():
        if k.endswith(("penetration", "foot_height", "contact")):
            continue  # these compare against the floor / zero motion, not against the GT
        assert float(v) < 1e-4, (k, float(v))
    total, _ = avatarposer_loss({"pose": batch["pose"][:, -1]}, t)
    assert float(total) < 1e-4
    total, _ = agrol_loss({"pose": batch["pose"]}, t)
    assert float(total) < 1e-6


def test_wrong_prediction_gives_positive_differentiable_loss(batch: dict[str, torch.Tensor]) -> None:
    t = make_targets(batch)
    gen = torch.Generator().manual_seed(0)
    pose = (batch["pose"] + 0.3 * torch.randn(batch["pose"].shape, generator=gen)).requires_grad_(True)
    out = {"pose": pose, "stage1_pose": pose, "stage1_positions": torch.zeros_like(t.positions)}
    for loss in (jlm_loss, agrol_loss):
        total, terms = loss(out, t)
        assert total.item() > 0.1 and torch.isfinite(total.detach())
        pose.grad = None
        total.backward()
        assert pose.grad is not None and pose.grad.abs().sum() > 0
    assert float(terms["rotation"].detach()) > 0
    _, jt = jlm_loss(out, t, JLMLossWeights())
    assert set(jt) == {
        "root",
        "local",
        "fk_positions",
        "hand",
        "velocity1",
        "velocity3",
        "velocity5",
        "contact",
        "penetration",
        "foot_height",
        "stage1_positions",
    }  # released: final pose only
    _, jt1 = jlm_loss(out, t, JLMLossWeights(stage1_pose_terms=True))
    assert set(jt1) == set(jt) | {"stage1_" + k for k in jt if k != "stage1_positions"}


def test_velocity_and_contact_terms() -> None:
    gt = torch.zeros(1, 10, 22, 3)
    moving = gt.clone()
    moving[:, :, :, 0] = torch.arange(10.0).view(1, 10, 1) * 0.02  # 2 cm/frame
    assert float(velocity_loss(gt, gt, 3)) == 0.0
    assert float(velocity_loss(moving, gt, 1)) == pytest.approx(0.02 / 3)  # x moves, y and z do not
    # GT feet still -> a moving prediction is penalised; a still prediction is not.
    assert float(foot_contact_loss(moving, gt)) > 0
    assert float(foot_contact_loss(gt, gt)) == 0.0
    # GT feet moving fast -> no contact, no penalty.
    assert float(foot_contact_loss(moving, moving * 5)) == 0.0


def test_penetration_only_below_floor() -> None:
    pos = torch.zeros(2, 3, 22, 3)
    pos[..., 2] = 0.1
    floor = torch.tensor([0.0, 0.2])
    # first sequence above its floor (0), second 10 cm below (0.2)
    assert float(penetration_loss(pos, floor)) == pytest.approx(0.05)


def test_root_relative_positions_put_pelvis_at_origin(batch: dict[str, torch.Tensor]) -> None:
    rr = root_relative_positions(batch["pose"], batch["offsets"])
    assert rr.shape == batch["positions"].shape
    assert float(rr[..., 0, :].abs().max()) == 0.0


def test_random_token_mask_masks_two_untracked_joints_per_frame() -> None:
    m = random_token_mask(3, 5, torch.Generator().manual_seed(0))
    assert m.shape == (3, 5, 22)
    np.testing.assert_array_equal(m.sum(-1).numpy(), 2)
    assert not m[..., [15, 20, 21]].any()


def _flip_frame(pose: torch.Tensor, frame: int, joint: int) -> torch.Tensor:
    """The pose with ``joint`` turned by 180 degrees about its first 6D column (x axis) at one frame: the
    second column changes sign, the first stays (what the shipped jlm did before issue 13)."""
    out = pose.clone()
    out[:, frame, joint * 6 + 3 : joint * 6 + 6] = -out[:, frame, joint * 6 + 3 : joint * 6 + 6]
    return out


@pytest.mark.parametrize("term", [global_rotation_loss, rotation_continuity_loss])
def test_rotation_terms_zero_on_gt_and_penalise_a_180_degree_flip(batch, term) -> None:
    gt_rot = global_rotations(pose_to_local(batch["pose"].float()))
    assert term(gt_rot, gt_rot).item() == 0.0
    for joint in (0, 9, 13, 20):  # the root, Spine3, a collar, a tracked wrist
        flipped = _flip_frame(batch["pose"].float(), frame=5, joint=joint).requires_grad_(True)
        pred_rot = global_rotations(pose_to_local(flipped))
        cos = ((pred_rot[:, 5, joint] * gt_rot[:, 5, joint]).sum((-1, -2)) - 1) / 2
        assert (torch.rad2deg(torch.arccos(cos.clamp(-1, 1))) > 170).all()
        loss = term(pred_rot, gt_rot)
        assert loss.item() > 1e-3
        loss.backward()
        assert flipped.grad is not None and flipped.grad[:, 5, joint * 6 : joint * 6 + 6].abs().sum() > 0


def test_rotation_terms_are_off_in_the_released_loss_and_on_as_options(batch) -> None:
    from policies.jlm import CONFIGS, REGISTRATION

    t = make_targets(batch)
    out = _gt_outputs(batch)
    out["pose"] = _flip_frame(out["pose"], frame=5, joint=9)
    _, released = jlm_loss(out, t)
    assert "global_rotation" not in released and "rotation_continuity" not in released
    assert CONFIGS["paper"].loss_global_rotation == 0.0 and CONFIGS["paper"].loss_rotation_continuity == 0.0
    _, paper_terms = REGISTRATION.loss(out, t, config=CONFIGS["paper"])
    assert paper_terms.keys() == released.keys()
    cfg = CONFIGS["small"].__class__(loss_global_rotation=2.0, loss_rotation_continuity=10.0)
    _, terms = REGISTRATION.loss(out, t, config=cfg)
    assert terms["global_rotation"].item() > 0 and terms["rotation_continuity"].item() > 0
    _, on_gt = REGISTRATION.loss(_gt_outputs(batch), t, config=cfg)
    assert on_gt["global_rotation"].item() < 1e-6 and on_gt["rotation_continuity"].item() < 1e-6


def test_torch_fk_by_depth_equals_the_numpy_fk() -> None:
    """``policies.geometry.forward_kinematics`` goes a tree level (depth) at a time; the core's numpy FK
    goes a run of joints at a time (``jlm_env.skeleton.tree_levels``). Same positions and rotations, any
    lead shape and root, and gradients reach every joint."""
    from jlm_env.skeleton import PARENTS, Skeleton, forward_kinematics
    from policies import geometry

    torch.manual_seed(0)
    d6 = torch.randn(3, 5, 22, 6, dtype=torch.float64, requires_grad=True)
    local = geometry.rot6d_to_matrix(d6)
    offsets = torch.from_numpy(Skeleton.smpl("neutral").offsets)
    root = torch.randn(3, 5, 3, dtype=torch.float64)
    pos, glob = geometry.forward_kinematics(local, root, offsets)
    ref_pos, ref_glob = forward_kinematics(local.detach().numpy(), root.numpy(), offsets.numpy())
    np.testing.assert_allclose(pos.detach().numpy(), ref_pos, atol=1e-12)
    np.testing.assert_allclose(glob.detach().numpy(), ref_glob, atol=1e-12)
    pos[..., 21, :].sum().backward()  # the right wrist hangs from joints 0, 3, 6, 9, 14, 17, 19, 21
    moved = d6.grad.abs().sum(dim=(0, 1, 3)) > 0
    chain, j = set(), 21
    while j >= 0:
        chain.add(j)
        j = PARENTS[j]
    assert set(np.flatnonzero(moved.numpy())) == chain - {21}  # a joint's own rotation does not move it
    with pytest.raises(ValueError, match="must come before"):
        geometry.fk_levels((-1, 2, 0))
