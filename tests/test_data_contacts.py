"""Floor height and contact labels on synthetic clips with a known floor."""

from __future__ import annotations

import numpy as np

from jlm_env.data.contacts import contact_labels, dbscan_1d, estimate_floor, with_floor_and_contacts
from jlm_env.motion import MotionClip
from jlm_env.rotations import Y_UP_TO_Z_UP
from jlm_env.skeleton import Skeleton


def test_dbscan_1d_clusters_and_noise() -> None:
    x = np.array([0.0, 0.004, 0.008, 0.5, 0.503, 0.506, 0.509, 1.0, 2.0, 0.012])
    labels = dbscan_1d(x, eps=0.005, min_samples=3)
    assert labels.tolist() == [0, 0, 0, 1, 1, 1, 1, -1, -1, 0]  # 0.012 is a border point of cluster 0
    assert (dbscan_1d(np.array([0.0, 1.0]), 0.005, 3) == -1).all()


def standing_clip(floor: float, fps: float = 60.0) -> tuple[MotionClip, float]:
    """Rest pose: 60 still frames on the floor, 60 frames sliding fast, 30 still frames on a 0.3 m box.
    Returns the clip and the toe height when standing on the floor."""
    skel = Skeleton.smpl("neutral")
    rest = skel.rest_positions()
    toe_below_pelvis = -rest[10, 1]  # rest y is up
    stand = floor + toe_below_pelvis + 0.002  # toes 2 mm above the floor
    n = 150
    trans = np.zeros((n, 3))
    trans[:, 2] = stand
    trans[60:120, 0] = np.arange(60) * 0.05 * (60.0 / fps)  # 5 cm per 60 fps frame: not still
    trans[60:120, 2] = stand + 0.2 * np.sin(np.linspace(0, np.pi, 60))
    trans[120:, 0] = trans[119, 0]
    trans[120:, 2] = stand + 0.3
    local = np.broadcast_to(np.eye(3), (n, 22, 3, 3)).copy()
    local[:, 0] = Y_UP_TO_Z_UP
    clip = MotionClip(fps, trans, local, skel.offsets, clip_id="stand")
    return clip, floor + 0.002


def test_floor_is_lowest_still_toe_cluster_minus_1cm() -> None:
    for floor in (0.0, -0.37, 1.2):
        clip, toe = standing_clip(floor)
        toes = clip.joint_positions[:60, [10, 11], 2]
        est = estimate_floor(clip.joint_positions, clip.fps)
        assert abs(est - (np.median(toes) - 0.01)) < 1e-9
        assert abs(est - (floor - 0.008)) < 0.01  # toes 2 mm above, minus the 1 cm margin (feet differ by mm)


def test_contacts_on_floor_not_in_flight_or_on_box() -> None:
    clip, _ = standing_clip(0.0)
    out = with_floor_and_contacts(clip)
    c = out.contacts
    assert c.shape == (150, 4) and c.dtype == bool
    assert c[:60].all()  # still and low: ankles < 8 cm, toes < 4 cm above the floor
    assert not c[61:119].any()  # sliding
    assert not c[121:].any()  # still but 30 cm up
    # Thresholds are speeds: the same motion at 120 fps gives the same labels.
    clip120, _ = standing_clip(0.0, fps=120.0)
    assert abs(estimate_floor(clip120.joint_positions, 120.0) - out.floor_height) < 1e-9


def test_height_limits_per_joint() -> None:
    clip, _ = standing_clip(0.0)
    pos = clip.joint_positions
    floor = float(pos[:60, 10, 2].min()) - 0.05  # toes 5 cm up: toes off (< 4 cm), ankles maybe
    labels = contact_labels(pos, floor, clip.fps)
    ankle_height = pos[0, 7, 2] - floor
    assert not labels[:60, 2:].any()
    assert labels[:60, :2].all() == (ankle_height < 0.08)


def test_no_still_toe_falls_back_to_lowest_toe() -> None:
    clip, _ = standing_clip(0.0)
    moving = clip[60:120]  # sliding the whole time: no still toe frame
    est = estimate_floor(moving.joint_positions, moving.fps)
    assert abs(est - (moving.joint_positions[:, [10, 11], 2].min() - 0.01)) < 1e-12
