"""Training-time augmentation of motion clips: left/right mirroring, rotation about the vertical axis,
body-size scaling and playback speed.

All act on a :class:`~jlm_env.motion.MotionClip` *before* the sparse signal is computed, so a tracker's
input (the signal of the augmented clip) and its targets (the augmented clip's rotations and positions)
always describe the same motion.

Mirroring reflects the world across the vertical plane x = 0, S_w = diag(-1, 1, 1) (world, Z-up), and the
body across its rest-frame sagittal plane, S_r = diag(-1, 1, 1) (SMPL rest frame, x = left). Joint j of
the mirrored body is the mirror image of joint MIRROR[j]:

    p'_j = S_w p_m(j)          G'_j = S_w G_m(j) S_r          L'_j = S_r L_m(j) S_r  (j > 0)
    L'_0 = S_w L_0 S_r         offsets'_j = S_r offsets_m(j)

SMPL offsets are not exactly left/right symmetric (a few mm), so the mirrored clip carries the *mirrored
offsets* (the rest skeleton's mirror image). Forward kinematics of the mirrored clip then reproduces the
mirrored positions exactly, and the signal, the targets and the FK used in the losses stay consistent.

Body-size scaling multiplies the rest offsets, the root path and the floor height by one factor s (a taller
or shorter person making the same motion: rotations and contact labels unchanged, every position times s).
Playback speed v resamples the clip at v source frames per frame (slerp of the local rotations, linear root;
contact labels from the nearest source frame), labelled at the clip's own rate. Both are off by default
(range 0), and then draw no random numbers, so older runs' batches are unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from jlm_env.data.resample import resample_slerp, resample_times
from jlm_env.motion import CONTACT_JOINTS, MotionClip
from jlm_env.rotations import matrix_to_rot6d, rot6d_to_matrix, rot_z
from jlm_env.signals import POS, ROT, ROT_VEL, VEL
from jlm_env.skeleton import MIRROR, TRACKED

#: Reflection across the world plane x = 0 (Z-up world) and across the rest-frame sagittal plane.
S_WORLD = np.diag([-1.0, 1.0, 1.0])
S_REST = np.diag([-1.0, 1.0, 1.0])
#: Column permutation of the (T, 4) contact labels under mirroring (left <-> right partner).
CONTACT_MIRROR: tuple[int, ...] = tuple(CONTACT_JOINTS.index(MIRROR[j]) for j in CONTACT_JOINTS)
#: Position of each tracked joint's mirror partner within TRACKED (head stays, wrists swap).
TRACKED_MIRROR: tuple[int, ...] = tuple(TRACKED.index(MIRROR[j]) for j in TRACKED)


@dataclass(frozen=True)
class AugmentConfig:
    """Which augmentations the window sampler applies (each with probability / range)."""

    mirror_probability: float = 0.5
    max_yaw_degrees: float = 180.0  # yaw drawn uniformly from [-max, max]; 0 turns it off
    body_scale_range: float = 0.0  # body-size factor drawn uniformly from [1 - r, 1 + r]; 0 turns it off
    speed_range: float = 0.0  # playback-speed factor drawn uniformly from [1 - r, 1 + r]; 0 turns it off

    def __post_init__(self) -> None:
        if not 0.0 <= self.mirror_probability <= 1.0:
            raise ValueError(f"mirror_probability must be in [0, 1], got {self.mirror_probability}")
        if not 0.0 <= self.max_yaw_degrees <= 180.0:
            raise ValueError(f"max_yaw_degrees must be in [0, 180], got {self.max_yaw_degrees}")
        for name in ("body_scale_range", "speed_range"):
            value = getattr(self, name)
            if not 0.0 <= value < 0.5:
                raise ValueError(f"{name} must be in [0, 0.5), got {value}")


def mirror_offsets(offsets: np.ndarray) -> np.ndarray:
    """(22, 3) rest offsets of the mirror-image skeleton."""
    return np.asarray(offsets)[list(MIRROR)] @ S_REST.T


def mirror_clip(clip: MotionClip) -> MotionClip:
    """The clip reflected across the vertical world plane x = 0, left and right swapped (see module doc)."""
    m = list(MIRROR)
    local = S_REST @ clip.local_rotations[:, m] @ S_REST
    local[:, 0] = S_WORLD @ clip.local_rotations[:, 0] @ S_REST
    contacts = None if clip.contacts is None else clip.contacts[:, list(CONTACT_MIRROR)]
    meta = dict(clip.metadata, mirrored=not clip.metadata.get("mirrored", False))
    return clip.with_(
        root_translation=clip.root_translation @ S_WORLD.T,
        local_rotations=local,
        offsets=mirror_offsets(clip.offsets),
        contacts=contacts,
        metadata=meta,
    )


def rotate_clip(clip: MotionClip, yaw_degrees: float) -> MotionClip:
    """The clip turned by ``yaw_degrees`` about the world's vertical (z) axis through the origin."""
    R = rot_z(yaw_degrees)
    local = clip.local_rotations.copy()
    local[:, 0] = R @ local[:, 0]
    meta = dict(clip.metadata, yaw_degrees=float(clip.metadata.get("yaw_degrees", 0.0)) + float(yaw_degrees))
    return clip.with_(root_translation=clip.root_translation @ R.T, local_rotations=local, metadata=meta)


def scale_clip(clip: MotionClip, scale: float) -> MotionClip:
    """The same motion by a body ``scale`` times the size: offsets, root path and floor height times
    ``scale`` (about the world origin), rotations and contact labels unchanged."""
    if scale <= 0:
        raise ValueError(f"scale must be positive, got {scale}")
    floor = None if clip.floor_height is None else float(clip.floor_height) * scale
    meta = dict(clip.metadata, body_scale=float(clip.metadata.get("body_scale", 1.0)) * scale)
    return clip.with_(
        root_translation=clip.root_translation * scale,
        offsets=clip.offsets * scale,
        floor_height=floor,
        metadata=meta,
    )


def retime_clip(clip: MotionClip, speed: float) -> MotionClip:
    """The clip played ``speed`` times as fast, at its own frame rate: slerp resampling at ``speed`` source
    frames per frame (``(T - 1) / speed + 1`` frames), contact labels from the nearest source frame."""
    if speed <= 0:
        raise ValueError(f"speed must be positive, got {speed}")
    if speed == 1.0:
        return clip
    rate = clip.fps / speed  # resampling to this rate steps ``speed`` source frames per output frame
    out = resample_slerp(clip, rate)
    contacts = None
    if clip.contacts is not None:
        nearest = np.rint(resample_times(clip.num_frames, clip.fps, rate)).astype(int)
        contacts = clip.contacts[np.minimum(nearest, clip.num_frames - 1)]
    meta = dict(clip.metadata, speed=float(clip.metadata.get("speed", 1.0)) * speed)
    return out.with_(fps=clip.fps, contacts=contacts, metadata=meta)


def augment_clip(
    clip: MotionClip, mirror: bool, yaw_degrees: float, scale: float = 1.0, speed: float = 1.0
) -> MotionClip:
    """Retime and scale (optionally), mirror (optionally), then rotate about the vertical axis."""
    out = retime_clip(clip, speed) if speed != 1.0 else clip
    out = scale_clip(out, scale) if scale != 1.0 else out
    out = mirror_clip(out) if mirror else out
    return rotate_clip(out, yaw_degrees) if yaw_degrees else out


def sample_augmentation(rng: np.random.Generator, config: AugmentConfig) -> tuple[bool, float]:
    """Draw (mirror, yaw_degrees) for one window."""
    mirror = bool(rng.random() < config.mirror_probability)
    yaw = (
        float(rng.uniform(-config.max_yaw_degrees, config.max_yaw_degrees)) if config.max_yaw_degrees else 0.0
    )
    return mirror, yaw


def sample_factor(rng: np.random.Generator, spread: float) -> float:
    """A factor drawn uniformly from [1 - spread, 1 + spread]; exactly 1 (and no draw) when spread is 0."""
    return float(rng.uniform(1.0 - spread, 1.0 + spread)) if spread else 1.0


# -------------------------------------------------------------------------------- signal-space twins


def _map_rot6(d6: np.ndarray, left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return matrix_to_rot6d(left @ rot6d_to_matrix(d6) @ right)


def mirror_signal(signal: np.ndarray) -> np.ndarray:
    """The 54-number signal of the mirrored clip, computed from the signal itself: head stays, the wrists
    swap, rotations R -> S_w R S_r, rotation deltas D -> S_r D S_r, positions and velocities -> S_w p."""
    s = np.asarray(signal, dtype=np.float64)
    lead = s.shape[:-1]
    k = list(TRACKED_MIRROR)
    rot = s[..., ROT].reshape(lead + (3, 6))[..., k, :]
    dro = s[..., ROT_VEL].reshape(lead + (3, 6))[..., k, :]
    pos = s[..., POS].reshape(lead + (3, 3))[..., k, :] @ S_WORLD.T
    vel = s[..., VEL].reshape(lead + (3, 3))[..., k, :] @ S_WORLD.T
    parts = [_map_rot6(rot, S_WORLD, S_REST), _map_rot6(dro, S_REST, S_REST), pos, vel]
    return np.concatenate([p.reshape(lead + (-1,)) for p in parts], -1).astype(np.float32)


def rotate_signal(signal: np.ndarray, yaw_degrees: float) -> np.ndarray:
    """The 54-number signal of the clip turned by ``yaw_degrees`` about the vertical axis (rotation
    deltas, expressed in each joint's own frame, are unchanged)."""
    s = np.asarray(signal, dtype=np.float64)
    lead = s.shape[:-1]
    R = rot_z(yaw_degrees)
    rot = _map_rot6(s[..., ROT].reshape(lead + (3, 6)), R, np.eye(3))
    pos = s[..., POS].reshape(lead + (3, 3)) @ R.T
    vel = s[..., VEL].reshape(lead + (3, 3)) @ R.T
    parts = [rot, s[..., ROT_VEL].reshape(lead + (3, 6)), pos, vel]
    return np.concatenate([p.reshape(lead + (-1,)) for p in parts], -1).astype(np.float32)
