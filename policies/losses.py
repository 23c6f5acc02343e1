"""Training losses of AvatarJLM, AvatarPoser and AGRoL (docs/conventions.md sections 8 and 9).

Every term is its own pure function of tensors; the paper's weights are the defaults of
:class:`JLMLossWeights`. Predicted global positions come from FK without translation followed by head
alignment: the body is translated so its FK head lands on the tracked head position (the signal's head
position), exactly as at test time. Terms follow the released AvatarJLM code: L1 means; the velocity
term compares displacements over 1, 3 and 5 frames; the foot-contact term pushes the predicted
displacement of feet (7, 10, 8, 11) to zero where the GT foot moves <= 1 cm/frame; penetration penalises
the lowest joint below the floor; foot height pulls toes (10, 11) to the floor where the GT contact
label is set; hand alignment compares the global wrist positions.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import torch
import torch.nn.functional as F

from jlm_env.signals import POS
from jlm_env.skeleton import HANDS, HEAD, NUM_JOINTS, PARENTS, TOES
from policies import geometry

Tensor = torch.Tensor
#: Columns of the (.., 4) contact labels (joints 7, 8, 10, 11) that belong to the toes 10, 11.
TOE_CONTACT_COLUMNS: tuple[int, int] = (2, 3)
#: Joint order of the reference foot-contact term (left ankle, left toe, right ankle, right toe).
CONTACT_LOSS_JOINTS: tuple[int, ...] = (7, 10, 8, 11)


# ------------------------------------------------------------------------------------------ kinematics


def pose_to_local(pose: Tensor) -> Tensor:
    """(..., 132) -> (..., 22, 3, 3) by Gram-Schmidt."""
    if pose.shape[-1] != NUM_JOINTS * 6:
        raise ValueError(f"a pose has 132 numbers, got last dimension {pose.shape[-1]}")
    return geometry.rot6d_to_matrix(pose.reshape(pose.shape[:-1] + (NUM_JOINTS, 6)))


def _per_frame_offsets(offsets: Tensor, lead: torch.Size) -> Tensor:
    """(B, 22, 3) -> broadcastable against (B, [W,] 22, 3)."""
    while offsets.dim() < len(lead) + 2:
        offsets = offsets.unsqueeze(1)
    return offsets


def root_relative_positions(pose: Tensor, offsets: Tensor) -> Tensor:
    """FK of a pose with the pelvis at the origin: (B, [W,] 132), (B, 22, 3) -> (B, [W,] 22, 3)."""
    local = pose_to_local(pose.float())
    pos, _ = geometry.forward_kinematics(local, None, _per_frame_offsets(offsets.float(), pose.shape[:-1]))
    return pos


def head_aligned_positions(root_relative: Tensor, head_position: Tensor) -> Tensor:
    """Translate root-relative joints (..., 22, 3) so that the head joint lands on ``head_position``."""
    return root_relative - root_relative[..., HEAD : HEAD + 1, :] + head_position.unsqueeze(-2)


def tracked_head_position(signal: Tensor) -> Tensor:
    """The tracked head position (..., 3) read from a (..., 54) signal."""
    return signal[..., POS][..., 0:3]


# ------------------------------------------------------------------------------------------ the terms


def root_orientation_loss(pred_pose: Tensor, gt_pose: Tensor) -> Tensor:
    """L1 on the 6D global root orientation."""
    return F.l1_loss(pred_pose[..., :6], gt_pose[..., :6])


def local_rotation_loss(pred_pose: Tensor, gt_pose: Tensor) -> Tensor:
    """L1 on the 21 local joint rotations (6D)."""
    return F.l1_loss(pred_pose[..., 6:], gt_pose[..., 6:])


def fk_position_loss(pred_root_relative: Tensor, gt_root_relative: Tensor) -> Tensor:
    """L1 on root-relative FK joint positions."""
    return F.l1_loss(pred_root_relative, gt_root_relative)


def stage1_position_loss(pred_head_relative: Tensor, gt_positions: Tensor) -> Tensor:
    """L1 of AvatarJLM's stage-1 head-relative joint positions against the GT ones."""
    gt = gt_positions - gt_positions[..., HEAD : HEAD + 1, :]
    return F.l1_loss(pred_head_relative, gt)


def hand_alignment_loss(pred_global: Tensor, gt_global: Tensor) -> Tensor:
    """L1 on the global (head-aligned) positions of the two wrists."""
    return F.l1_loss(pred_global[..., list(HANDS), :], gt_global[..., list(HANDS), :])


def velocity_loss(pred_global: Tensor, gt_global: Tensor, interval: int = 1) -> Tensor:
    """L1 on global joint displacements over ``interval`` frames, (B, W, 22, 3), non-overlapping steps
    as the reference code takes them."""
    if pred_global.shape[1] <= interval:
        return pred_global.new_zeros(())
    k = interval
    return F.l1_loss(pred_global[:, k::k] - pred_global[:, :-k:k], gt_global[:, k::k] - gt_global[:, :-k:k])


def global_rotations(local: Tensor) -> Tensor:
    """(..., 22, 3, 3) local rotations -> global ones along the kinematic tree (the root's is its own)."""
    glob = [local[..., 0, :, :]]
    for j in range(1, NUM_JOINTS):
        glob.append(glob[PARENTS[j]] @ local[..., j, :, :])
    return torch.stack(glob, dim=-3)


def global_rotation_loss(pred_global_rot: Tensor, gt_global_rot: Tensor) -> Tensor:
    """L1 on the global rotation matrices (..., 22, 3, 3) of every joint (ours, not in the paper). Unlike
    the 6D L1 terms it sees the whole chain: a joint twisted by 180 degrees about one of its axes, whether
    or not its parents compensate in FK, differs from the target by up to 2 in six of the nine entries."""
    return F.l1_loss(pred_global_rot, gt_global_rot)


def rotation_continuity_loss(pred_global_rot: Tensor, gt_global_rot: Tensor) -> Tensor:
    """L1 between the predicted and the ground-truth frame-to-frame changes of the global rotation
    matrices, (B, W, 22, 3, 3) (ours, not in the paper): a single-frame flip and back costs two frames of
    changes of up to 2 per entry, where real motion changes a few hundredths per frame."""
    if pred_global_rot.shape[1] < 2:
        return pred_global_rot.new_zeros(())
    return F.l1_loss(
        pred_global_rot[:, 1:] - pred_global_rot[:, :-1], gt_global_rot[:, 1:] - gt_global_rot[:, :-1]
    )


def foot_contact_loss(pred_global: Tensor, gt_global: Tensor, threshold: float = 0.01) -> Tensor:
    """Feet that do not move in the GT (<= ``threshold`` m/frame) should not move in the prediction:
    L1 of their predicted displacement towards zero (zeros elsewhere, mean over all elements)."""
    j = list(CONTACT_LOSS_JOINTS)
    gt_disp = torch.linalg.norm(gt_global[:, 1:, j] - gt_global[:, :-1, j], dim=-1)
    mask = (gt_disp <= threshold).unsqueeze(-1).to(pred_global.dtype)
    pred_disp = (pred_global[:, 1:, j] - pred_global[:, :-1, j]) * mask
    return pred_disp.abs().mean()


def penetration_loss(pred_global: Tensor, floor: Tensor) -> Tensor:
    """Mean depth of the lowest predicted joint below the floor (0 where it is above)."""
    lowest = pred_global[..., 2].min(dim=-1).values  # (B, W)
    return torch.relu(floor.view(-1, *([1] * (lowest.dim() - 1))) - lowest).mean()


def foot_height_loss(pred_global: Tensor, floor: Tensor, contacts: Tensor) -> Tensor:
    """Toes (10, 11) labelled in contact should be at floor height: mean |z - floor| x contact."""
    z = pred_global[..., list(TOES), 2]  # (B, W, 2)
    fl = floor.view(-1, *([1] * (z.dim() - 1)))
    c = contacts[..., list(TOE_CONTACT_COLUMNS)].to(z.dtype)
    return ((z - fl).abs() * c).mean()


# ------------------------------------------------------------------------------------------ the sums


@dataclass(frozen=True)
class JLMLossWeights:
    """AvatarJLM's loss weights (docs/conventions.md section 8)."""

    stage1_positions: float = 1.0
    root: float = 0.02
    local: float = 2.0
    fk_positions: float = 5.0
    hand: float = 5.0
    velocity: float = 50.0  # interval k weighs velocity / k
    velocity_intervals: tuple[int, ...] = (1, 3, 5)
    contact: float = 20.0
    penetration: float = 1.0
    foot_height: float = 0.5
    #: Ours, 0 (off) in the paper's loss: L1 on the global rotation matrices of all 22 joints, and L1 on their
    #: frame-to-frame changes against the ground truth's (:func:`global_rotation_loss`,
    #: :func:`rotation_continuity_loss`).
    global_rotation: float = 0.0
    rotation_continuity: float = 0.0
    #: Also apply every pose term to the stage-1 pose. The released training does not (its prediction lists
    #: hold the final pose only; stage 1 is supervised by its head-relative positions and through the tokens).
    stage1_pose_terms: bool = False


@dataclass(frozen=True)
class Targets:
    """What the losses compare against, computed once per batch."""

    pose: Tensor  # (B, W, 132)
    positions: Tensor  # (B, W, 22, 3) global
    root_relative: Tensor  # (B, W, 22, 3)
    head: Tensor  # (B, W, 3) tracked head position
    contacts: Tensor  # (B, W, 4)
    floor: Tensor  # (B,)
    offsets: Tensor  # (B, 22, 3)


def make_targets(batch: Mapping[str, Tensor]) -> Targets:
    """Targets of a :mod:`policies.data` batch (GT root-relative FK recomputed from the GT pose)."""
    with torch.no_grad():
        rr = root_relative_positions(batch["pose"], batch["offsets"])
    return Targets(
        pose=batch["pose"].float(),
        positions=batch["positions"].float(),
        root_relative=rr,
        head=tracked_head_position(batch["signal"].float()),
        contacts=batch["contacts"].float(),
        floor=batch["floor"].float(),
        offsets=batch["offsets"].float(),
    )


def _last(t: Targets) -> Targets:
    """Targets of the last frame only (for trackers that output one frame)."""
    return Targets(
        t.pose[:, -1],
        t.positions[:, -1],
        t.root_relative[:, -1],
        t.head[:, -1],
        t.contacts[:, -1],
        t.floor,
        t.offsets,
    )


def jlm_pose_terms(pose: Tensor, t: Targets, w: JLMLossWeights, prefix: str = "") -> dict[str, Tensor]:
    """All AvatarJLM terms that act on one predicted pose sequence (B, W, 132), weighted."""
    rr = root_relative_positions(pose, t.offsets)
    glob = head_aligned_positions(rr, t.head)
    terms = {
        "root": w.root * root_orientation_loss(pose, t.pose),
        "local": w.local * local_rotation_loss(pose, t.pose),
        "fk_positions": w.fk_positions * fk_position_loss(rr, t.root_relative),
        "hand": w.hand * hand_alignment_loss(glob, t.positions),
        "contact": w.contact * foot_contact_loss(glob, t.positions),
        "penetration": w.penetration * penetration_loss(glob, t.floor),
        "foot_height": w.foot_height * foot_height_loss(glob, t.floor, t.contacts),
    }
    for k in w.velocity_intervals:
        terms[f"velocity{k}"] = (w.velocity / k) * velocity_loss(glob, t.positions, k)
    if w.global_rotation or w.rotation_continuity:
        pred_rot = global_rotations(pose_to_local(pose.float()))
        with torch.no_grad():
            gt_rot = global_rotations(pose_to_local(t.pose))
        if w.global_rotation:
            terms["global_rotation"] = w.global_rotation * global_rotation_loss(pred_rot, gt_rot)
        if w.rotation_continuity and pose.dim() >= 3:
            terms["rotation_continuity"] = w.rotation_continuity * rotation_continuity_loss(pred_rot, gt_rot)
    return {prefix + k: v for k, v in terms.items()}


def jlm_loss(
    outputs: Mapping[str, Tensor], t: Targets, w: JLMLossWeights = JLMLossWeights()
) -> tuple[Tensor, dict[str, Tensor]]:
    """AvatarJLM as released: every pose term on the final pose, plus the stage-1 head-relative position
    term (``w.stage1_pose_terms`` adds the pose terms on the stage-1 pose as well, an option)."""
    terms = jlm_pose_terms(outputs["pose"], t, w)
    if w.stage1_pose_terms and "stage1_pose" in outputs:
        terms.update(jlm_pose_terms(outputs["stage1_pose"], t, w, prefix="stage1_"))
    if "stage1_positions" in outputs:
        terms["stage1_positions"] = w.stage1_positions * stage1_position_loss(
            outputs["stage1_positions"], t.positions
        )
    return sum(terms.values()), terms


def avatarposer_loss(
    outputs: Mapping[str, Tensor], t: Targets, root: float = 0.02, local: float = 1.0, positions: float = 1.0
) -> tuple[Tensor, dict[str, Tensor]]:
    """AvatarPoser: L1 root orientation (0.02), local rotations (1), root-relative FK positions (1),
    on the frames the tracker outputs (the last one for a (B, 132) output)."""
    pose = outputs["pose"]
    tt = _last(t) if pose.dim() == 2 else t
    rr = root_relative_positions(pose, tt.offsets)
    terms = {
        "root": root * root_orientation_loss(pose, tt.pose),
        "local": local * local_rotation_loss(pose, tt.pose),
        "fk_positions": positions * fk_position_loss(rr, tt.root_relative),
    }
    return sum(terms.values()), terms


def agrol_loss(
    outputs: Mapping[str, Tensor],
    t: Targets,
    rotation: float = 1.0,
    positions: float = 1.0,
    velocity: float = 1.0,
) -> tuple[Tensor, dict[str, Tensor]]:
    """AGRoL: MSE on the 6D rotations, on root-relative FK joint positions and on the frame-to-frame
    change of the 6D rotations (its velocity term)."""
    pose = outputs["pose"]
    rr = root_relative_positions(pose, t.offsets)
    terms = {
        "rotation": rotation * F.mse_loss(pose, t.pose),
        "positions": positions * F.mse_loss(rr, t.root_relative),
        "velocity": velocity * F.mse_loss(pose[:, 1:] - pose[:, :-1], t.pose[:, 1:] - t.pose[:, :-1]),
    }
    return sum(terms.values()), terms


def random_token_mask(
    batch: int,
    window: int,
    generator: torch.Generator,
    per_frame: int = 2,
    tracked: tuple[int, ...] = (HEAD,) + HANDS,
) -> Tensor:
    """AvatarJLM's masked training: (B, W, 22) bool, True on ``per_frame`` random non-tracked joints of
    every frame (their tokens are set to 0.01 by the model)."""
    candidates = torch.tensor([j for j in range(NUM_JOINTS) if j not in tracked])
    scores = torch.rand(batch, window, len(candidates), generator=generator)
    pick = candidates[scores.argsort(dim=-1)[..., :per_frame]]
    mask = torch.zeros(batch, window, NUM_JOINTS, dtype=torch.bool)
    mask.scatter_(-1, pick, True)
    return mask
