"""Forward kinematics a run of the tree at a time (jlm_env.skeleton) against the plain joint-by-joint
definition: each joint its parent's position plus its offset turned by its parent's global rotation."""

from __future__ import annotations

import numpy as np
import pytest

from jlm_env.rotations import rot6d_to_matrix
from jlm_env.skeleton import PARENTS, Skeleton, forward_kinematics, joint_positions, tree_levels

OFFSETS = Skeleton.smpl("neutral").offsets


def joint_by_joint(local, root, offsets, parents):
    """The definition, one joint at a time (frame-major arrays)."""
    glob, pos = np.empty_like(local), np.empty(local.shape[:-1])
    glob[..., 0, :, :] = local[..., 0, :, :]
    pos[..., 0, :] = 0.0 if root is None else root
    for j in range(1, len(parents)):
        p, off = parents[j], offsets[..., j, :]
        glob[..., j, :, :] = glob[..., p, :, :] @ local[..., j, :, :]
        pos[..., j, :] = pos[..., p, :] + (glob[..., p, :, :] @ off[..., None])[..., 0]
    return pos, glob


def rotations(shape, seed):
    return rot6d_to_matrix(np.random.default_rng(seed).normal(size=shape + (6,)))


@pytest.mark.parametrize("lead", [(), (7,), (3, 5)])
def test_forward_kinematics_by_runs_is_the_joint_by_joint_definition(lead):
    rng = np.random.default_rng(len(lead))
    local = rotations(lead + (22,), seed=1)
    root = rng.normal(size=lead + (3,))
    per_frame = OFFSETS * rng.uniform(0.8, 1.2, size=lead + (1, 1))  # a body per frame
    for offsets in (OFFSETS, per_frame):
        for r in (root, None):
            pos, glob = forward_kinematics(local, r, offsets)
            want_pos, want_glob = joint_by_joint(local, r, np.broadcast_to(offsets, lead + (22, 3)), PARENTS)
            assert pos.shape == lead + (22, 3) and glob.shape == lead + (22, 3, 3)
            np.testing.assert_allclose(pos, want_pos, rtol=0, atol=1e-13)
            np.testing.assert_allclose(glob, want_glob, rtol=0, atol=1e-13)
    assert np.array_equal(joint_positions(local, OFFSETS), forward_kinematics(local, None, OFFSETS)[0])


def test_another_tree_and_the_runs_of_smpls():
    parents = (-1, 0, 1, 0, 3, 4, 2)  # two chains; joint 6 hangs from the first, after the second began
    assert [(a, b) for a, b, _, _ in tree_levels(parents)] == [(1, 2), (2, 4), (4, 5), (5, 7)]
    local, offsets = rotations((4, 7), seed=3), np.random.default_rng(3).normal(size=(7, 3))
    pos, glob = forward_kinematics(local, None, offsets, parents)
    want_pos, want_glob = joint_by_joint(local, None, np.broadcast_to(offsets, (4, 7, 3)), parents)
    np.testing.assert_allclose(pos, want_pos, rtol=0, atol=1e-13)
    np.testing.assert_allclose(glob, want_glob, rtol=0, atol=1e-13)
    runs = tree_levels(PARENTS)
    assert [(a, b) for a, b, _, _ in runs] == [
        (1, 4),
        (4, 7),
        (7, 10),
        (10, 15),
        (15, 18),
        (18, 20),
        (20, 22),
    ]
    assert not runs[-1][3]  # the last run (the wrists) holds no parent: joint_positions skips its product
    with pytest.raises(ValueError, match="after its parent"):
        tree_levels((-1, 2, 0))


def test_a_list_of_parents_and_a_lone_root_work_too():
    local = rotations((2, 3), seed=5)
    offsets = np.random.default_rng(5).normal(size=(3, 3))
    pos, _ = forward_kinematics(local, None, offsets, [-1, 0, 1])
    assert np.array_equal(pos, forward_kinematics(local, None, offsets, (-1, 0, 1))[0])
    lone, glob = forward_kinematics(local[:, :1], np.ones((2, 3)), offsets[:1], (-1,))
    assert np.array_equal(lone, np.ones((2, 1, 3))) and np.array_equal(glob, local[:, :1])
