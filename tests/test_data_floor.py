"""Putting a clip on its floor (``floor="plane"``, the default): the floor plane levelled, the floor height
under the planted SMPL soles, toes turned onto it; ``floor="height"`` is exactly the rule before."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from jlm_env.cli import main
from jlm_env.data.contacts import floor_median, with_floor_and_contacts
from jlm_env.data.dataset import DatasetIndex, convert_file
from jlm_env.data.floor import (
    FEET,
    FLOOR_MODES,
    box_bottoms,
    fit_floor_plane,
    foot_box,
    level_clip,
    put_on_floor,
    sole_floor,
    sole_heights,
    toes_onto_floor,
)
from jlm_env.data.importers import ImportOptions
from jlm_env.motion import MotionClip
from jlm_env.rotations import Y_UP_TO_Z_UP, axis_angle_to_matrix, rot_x
from jlm_env.skeleton import NUM_JOINTS, Skeleton

HOLD, MOVE = 30, 10  # frames standing still at each footprint, frames moving to the next


def standing_walk(spots: np.ndarray, skeleton: str = "neutral", fps: float = 60.0) -> MotionClip:
    """The rest pose standing still at each horizontal spot (k, 2) in turn (HOLD frames), gliding between
    them (MOVE frames), on a level floor (toes 2 cm up)."""
    sk = Skeleton.smpl(skeleton)
    local = np.tile(np.eye(3), (1, NUM_JOINTS, 1, 1))
    local[:, 0] = Y_UP_TO_Z_UP
    rest = MotionClip(fps, np.zeros((1, 3)), local, sk.offsets)
    lift = 0.02 - rest.joint_positions[0, 10, 2]
    path = []
    for a, b in zip(spots, np.concatenate([spots[1:], spots[-1:]]), strict=True):
        path += [a] * HOLD + [a + (b - a) * (i + 1) / MOVE for i in range(MOVE)]
    xy = np.array(path[: -MOVE or None])
    root = np.concatenate([xy, np.full((len(xy), 1), lift)], axis=1)
    return MotionClip(
        fps, root, np.repeat(local, len(xy), axis=0), sk.offsets, clip_id="walk", source="synthetic"
    )


def tilted(clip: MotionClip, turn: np.ndarray) -> MotionClip:
    """The whole clip turned by ``turn`` about the origin (its floor tilts with it)."""
    local = clip.local_rotations.copy()
    local[:, 0] = turn @ local[:, 0]
    return clip.with_(root_translation=clip.root_translation @ turn.T, local_rotations=local)


def still_toe_heights(clip: MotionClip) -> np.ndarray:
    return clip.joint_positions[HOLD // 2 :: HOLD + MOVE, [10, 11], 2]


LINE = np.stack([np.full(8, 0.2), np.linspace(0.0, 3.5, 8)], axis=1)  # a walk along +y
GRID = np.array([(x, y) for x in (0.0, 0.7, 1.4) for y in (0.0, 0.7, 1.4)])


@pytest.mark.parametrize(
    "spots, axis, deg",
    [(LINE, [1.0, 0.0, 0.0], 1.0), (LINE, [1.0, 0.0, 0.0], -2.5), (GRID, [1.0, 1.0, 0.0], 1.5)],
)
def test_a_tilted_floor_is_levelled(spots: np.ndarray, axis: list[float], deg: float) -> None:
    flat = standing_walk(spots)
    turn = axis_angle_to_matrix(np.radians(deg) * np.array(axis) / np.linalg.norm(axis))
    clip = tilted(flat, turn)
    assert np.ptp(still_toe_heights(clip)) > 0.05  # the feet climb with the floor
    level = level_clip(clip)
    assert abs(level.metadata["floor_tilt_deg"] - abs(deg)) < 0.05, level.metadata
    plane = level.metadata["floor_plane"]
    assert plane["axes"] == (2 if spots is GRID else 1) and plane["inliers"] == plane["cells"]
    again = fit_floor_plane(level.joint_positions, level.fps)
    assert again is not None and again.tilt_deg < 0.05
    # Every footprint on one level floor, to 0.02 deg over the walk (the SMPL rest toes, 0.8 mm apart in
    # height, bias a slope across the grid by 0.008 deg).
    extent = np.ptp(spots, axis=0).max()
    climb = np.ptp(still_toe_heights(level) - still_toe_heights(flat), axis=0).max()
    assert climb < extent * np.tan(np.radians(0.02)), climb
    # A rigid turn: every joint but the root keeps its rotation, every bone its length and relative place.
    assert np.array_equal(level.local_rotations[:, 1:], clip.local_rotations[:, 1:])
    rel = level.joint_positions - level.joint_positions[:, :1]
    np.testing.assert_allclose(
        np.linalg.norm(rel, axis=-1),
        np.linalg.norm(flat.joint_positions - flat.joint_positions[:, :1], axis=-1),
        atol=1e-12,
    )


@pytest.mark.parametrize("deg", [0.0, 0.1, 4.0])
def test_a_level_or_steep_floor_is_left_untouched(deg: float) -> None:
    """Level (or below the 0.2 deg that is levelled, or steeper than the 3 deg that is a floor): the
    same arrays, bit for bit."""
    clip = tilted(standing_walk(LINE), rot_x(deg))
    for out in (level_clip(clip), level_clip(clip, "height")):
        assert out.metadata["floor_tilt_deg"] == 0.0
        assert np.array_equal(out.root_translation, clip.root_translation)
        assert np.array_equal(out.local_rotations, clip.local_rotations)
    plane = level_clip(clip).metadata["floor_plane"]
    assert deg == 4.0 or abs(plane["tilt_deg"] - deg) < 0.05  # 4 deg: no floor within 3 deg fits
    with pytest.raises(ValueError, match="floor must be one of"):
        level_clip(clip, "slope")


def test_standing_still_has_no_plane_to_fit() -> None:
    still = standing_walk(LINE[:1])  # one spot: fewer footprint cells than a fit needs
    out = level_clip(still)
    assert out.metadata["floor_plane"] is None and np.array_equal(
        out.root_translation, still.root_translation
    )


@pytest.mark.parametrize("skeleton", ["neutral", "male"])
def test_foot_boxes_are_the_humanoids(synthetic_clip: MotionClip, skeleton: str) -> None:
    """The sole geometry here is the MuJoCo humanoid's (its heel box follows the skeleton's foot bone)."""
    from jlm_env.physics.replay import Replayer

    clip = synthetic_clip.with_(offsets=Skeleton.smpl(skeleton).offsets)
    rep = Replayer()
    rep.set_offsets(clip.offsets)
    floor = 0.1
    res = rep.replay(clip.root_translation, clip.local_rotations, floor, fps=clip.fps, residual=False)
    glob, pos = clip.global_rotations, clip.joint_positions
    ours = [
        box_bottoms(glob[:, j], pos[:, j], foot_box(clip.offsets, j))
        for ankle, toe in FEET
        for j in (ankle, toe)
    ]
    np.testing.assert_allclose(np.stack(ours, axis=1) - floor, res.foot_geom_height, atol=1e-9)


def test_the_floor_lies_under_the_planted_soles() -> None:
    clip = standing_walk(LINE)
    soles = sole_heights(clip)
    floor = sole_floor(clip)
    # The SMPL rest feet: soles flat in time, the right one 1.8 mm below the left; the floor is under it.
    assert np.ptp(soles, axis=0).max() < 1e-12 and soles[0, 0] - soles[0, 1] == pytest.approx(
        0.0018, abs=1e-4
    )
    assert floor == pytest.approx(soles[0, 1], abs=1e-12)
    # A flat SMPL toe box reaches 1.45 cm below its joint (the toe-joint rule assumed 1 cm).
    _, pos, half = foot_box(clip.offsets, 10)
    assert half[1] - pos[1] == pytest.approx(0.0145, abs=1e-12)
    # A glitch of a few frames with one foot lower is not the floor (07_05 starts with one).
    local = clip.local_rotations.copy()
    local[:4, 2] = rot_x(-8.0) @ local[:4, 2]  # the right leg swung: its foot dips, still, for 4 frames
    glitch = clip.with_(local_rotations=local)
    assert sole_heights(glitch)[:4, 1].max() < floor - 0.005
    assert sole_floor(glitch) == pytest.approx(floor, abs=1e-12)


def test_feet_not_on_their_soles_do_not_set_the_floor() -> None:
    """Feet on their side (a kneel, floor work) give no sole samples: the toe-joint rule's median, less a
    flat toe box's depth."""
    clip = standing_walk(LINE)
    local = clip.local_rotations.copy()
    roll = axis_angle_to_matrix(np.array([0.0, 0.0, np.pi / 2]))  # about the foot's forward axis
    local[:, 7] = local[:, 8] = roll
    side = clip.with_(local_rotations=local)
    assert (side.global_rotations[:, [7, 8], 2, 1] < 0.5).all()
    expected = floor_median(side.joint_positions, side.fps) - 0.0145
    assert sole_floor(side) == pytest.approx(expected, abs=1e-9)


def test_toes_are_turned_onto_the_floor() -> None:
    clip = standing_walk(LINE)
    floor = sole_floor(clip)
    local = clip.local_rotations.copy()
    down = slice(50, 60)
    local[down, 10] = rot_x(25.0)  # left toe bent down (tip 3 cm into the floor)
    local[100:110, 11] = axis_angle_to_matrix(np.array([0.0, 0.35, 0.0]))  # right toe turned in: still flat
    local[150:160, 7] = rot_x(180.0)  # left foot upside down (a kneel on the instep): left alone too
    local[150:160, 10] = rot_x(25.0)
    bent = with_floor_and_contacts(clip.with_(local_rotations=local), floor=floor)
    out = toes_onto_floor(bent)
    box = foot_box(out.offsets, 10)
    before = box_bottoms(bent.global_rotations[:, 10], bent.joint_positions[:, 10], box)
    after = box_bottoms(out.global_rotations[:, 10], out.joint_positions[:, 10], box)
    assert before[down].max() < floor - 0.02
    np.testing.assert_allclose(after[down], floor, atol=1e-6)  # the least turn: just onto the floor
    changed = np.flatnonzero(np.abs(out.local_rotations - bent.local_rotations).max(axis=(2, 3)).max(axis=1))
    assert set(changed) == set(range(50, 60)) and out.metadata["toes_onto_floor"] == {
        "L_Foot": 10,
        "R_Foot": 0,
    }
    assert np.array_equal(out.joint_positions, bent.joint_positions)  # no joint moves: a toe has no child
    # The turn keeps the toe's heading: its forward axis stays in the foot's vertical plane.
    fwd = out.global_rotations[down, 10][:, :, 2]
    assert np.abs(fwd[:, 0]).max() < 1e-9


def test_put_on_floor_modes(synthetic_clip: MotionClip) -> None:
    assert FLOOR_MODES == ("plane", "height")
    clip = tilted(standing_walk(LINE), rot_x(1.0))
    old = with_floor_and_contacts(clip)
    for out in (put_on_floor(clip, "height"), put_on_floor(clip, "plane", recipe="released")):
        released = out.metadata["contact_recipe"] == "released"
        ref = with_floor_and_contacts(clip, "released") if released else old
        assert out.floor_height == ref.floor_height and np.array_equal(out.contacts, ref.contacts)
        assert np.array_equal(out.local_rotations, clip.local_rotations) and out.metadata["floor"] == "height"
    new = put_on_floor(clip)
    assert new.metadata["floor"] == "plane" and abs(new.metadata["floor_tilt_deg"] - 1.0) < 0.05
    assert new.contacts.mean() > old.contacts.mean()  # on the tilted floor one height missed half the steps
    with pytest.raises(ValueError, match="floor must be one of"):
        put_on_floor(clip, "tilt")
    with pytest.raises(ValueError, match="floor must be one of"):
        ImportOptions(floor="tilt")


def test_the_losses_floor_is_at_the_planted_toe_joints() -> None:
    from jlm_env.pipeline import floor_of, toe_joint_floor_of
    from policies.data import window_arrays

    clip = tilted(standing_walk(LINE), rot_x(1.0))
    on_soles, on_toes = put_on_floor(clip), put_on_floor(clip, "height")
    # Under the soles the toe joints of a flat foot stand the toe box's depth (1.45 cm) higher.
    assert toe_joint_floor_of(on_soles) == pytest.approx(floor_of(on_soles) + 0.0145, abs=1e-4)
    assert toe_joint_floor_of(on_toes) == floor_of(on_toes)  # the toe-joint floor is that height already
    assert window_arrays(on_soles[:30])["floor"] == pytest.approx(toe_joint_floor_of(on_soles), abs=1e-6)


def test_a_cmu_walk_stands_on_its_floor(shared_data: Path) -> None:
    """07_10 (a walk, 151 frames): its floor climbs 1.08 deg along the path; levelled, its soles on the
    floor and its toes on it at push-off, the ground truth's MuJoCo replay penetrates 0.2 cm on average
    (1.5 cm at v2's single toe-joint height once levelled), and each foot is labelled in contact on more
    than 30 % of the frames (20 % and 30 % before)."""
    from jlm_env.metrics.physical import physical_metrics
    from jlm_env.physics.replay import Replayer

    bvh = shared_data / "cmu-bvh" / "07_10.bvh"
    old = convert_file(bvh, ImportOptions(floor="height"))
    assert old.floor_height == pytest.approx(-0.01710703420656111, abs=1e-12)  # the v2 cache's clip
    assert old.contacts.sum(axis=0).tolist() == [21, 9, 29, 36]
    clip = convert_file(bvh)
    assert clip.metadata["floor"] == "plane" and 1.0 < clip.metadata["floor_tilt_deg"] < 1.2
    per_foot = [clip.contacts[:, [0, 2]].any(axis=1).mean(), clip.contacts[:, [1, 3]].any(axis=1).mean()]
    assert min(per_foot) > 0.3, per_foot
    rep = Replayer()
    rep.set_offsets(clip.offsets)
    res = rep.replay(clip.root_translation[1:], clip.local_rotations[1:], clip.floor_height, fps=clip.fps)
    m = physical_metrics(res, res)
    assert m["Penetration"] < 0.5 and m["Floating"] < 0.5 and m["Residual%BW"] < 30.0, m


def test_floor_option_on_the_command_line(shared_data: Path, tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    (src / "07_10.bvh").symlink_to(shared_data / "cmu-bvh" / "07_10.bvh")
    for mode in FLOOR_MODES:
        out = tmp_path / mode
        assert main(["data", "import", str(src), "--out", str(out), "--floor", mode, "--no-progress"]) == 0
        index = DatasetIndex.load(out)
        assert index.options["floor"] == mode
        clip = index.load_clip("07_10")
        assert clip.metadata["floor"] == mode and (clip.metadata["floor_tilt_deg"] > 1.0) == (mode == "plane")
