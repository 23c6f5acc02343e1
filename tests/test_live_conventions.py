"""Live coordinate conventions: round trips in both directions, and hand-built examples of each."""

from __future__ import annotations

import numpy as np
import pytest

from jlm_env import rotations
from jlm_env.live.conventions import CONVENTIONS, get_convention, matrix_to_quat, quat_to_matrix
from jlm_env.rotations import Y_UP_TO_Z_UP

S2 = np.sqrt(0.5)


def random_rotations(n: int, seed: int = 0) -> np.ndarray:
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return rotations.quat_to_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True))


def same_quat(a, b, tol: float = 1e-12) -> bool:
    a, b = np.asarray(a, float), np.asarray(b, float)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < tol


@pytest.mark.parametrize("name", list(CONVENTIONS))
def test_round_trips(name):
    conv = get_convention(name)
    R = random_rotations(50)
    p = np.random.default_rng(1).normal(size=(50, 3))
    assert np.allclose(conv.position_out(conv.position_in(p)), p, atol=1e-12)
    assert np.allclose(conv.position_in(conv.position_out(p)), p, atol=1e-12)
    assert np.allclose(conv.rotation_out(conv.rotation_in(R)), R, atol=1e-12)
    assert np.allclose(conv.rotation_in(conv.rotation_out(R)), R, atol=1e-12)
    wire = conv.matrix_to_quat(R)
    assert np.allclose(conv.quat_to_matrix(wire), R, atol=1e-12)
    # every direction keeps a rotation a rotation, in Unity's left-handed frame too
    for out in (conv.rotation_in(R), conv.rotation_out(R), conv.local_rotation_out(R)):
        assert np.allclose(np.linalg.det(out), 1.0)
        assert np.allclose(out @ np.swapaxes(out, -1, -2), np.eye(3), atol=1e-12)


@pytest.mark.parametrize("name", list(CONVENTIONS))
def test_local_rotations_compose_like_the_global_ones(name):
    """parent_out^T child_out == local_out(parent^T child): a client rig gets consistent frames."""
    conv = get_convention(name)
    parent, child = random_rotations(20, 2), random_rotations(20, 3)
    local = np.swapaxes(parent, -1, -2) @ child
    lhs = np.swapaxes(conv.rotation_out(parent), -1, -2) @ conv.rotation_out(child)
    assert np.allclose(lhs, conv.local_rotation_out(local), atol=1e-12)


def test_openxr_examples():
    xr = get_convention("openxr")
    # a headset 1.6 m up, 2 m in front of the origin (-Z is forward): ours is Z up, OpenXR's -Z is our +y
    assert np.allclose(xr.position_in([0.3, 1.6, -2.0]), [0.3, 2.0, 1.6])
    # identity orientation: looking along -Z, i.e. our +y; head up is our +z; the head's left is our -x
    R, _ = xr.pose_in([0, 0, 0], [0, 0, 0, 1])
    assert (
        np.allclose(R[:, 2], [0, 1, 0])
        and np.allclose(R[:, 1], [0, 0, 1])
        and np.allclose(R[:, 0], [-1, 0, 0])
    )
    # +90 deg about +Y (right-handed: counter-clockwise seen from above) turns -Z towards -X: ours -x
    R, _ = xr.pose_in([0, 0, 0], [0, S2, 0, S2])
    assert np.allclose(R[:, 2], [-1, 0, 0]) and np.allclose(R[:, 1], [0, 0, 1])
    # looking up by 90 deg (about +X): forward becomes +Y (OpenXR up) = our +z
    R, _ = xr.pose_in([0, 0, 0], [S2, 0, 0, S2])
    assert np.allclose(R[:, 2], [0, 0, 1])
    # the SMPL rest body (root = Y_UP_TO_Z_UP, facing our -y) faces OpenXR +Z: 180 deg about Y
    assert same_quat(xr.matrix_to_quat(xr.rotation_out(Y_UP_TO_Z_UP)), [0, 1, 0, 0])
    # a local rotation in the client's joint frame (x right, y up, -z forward): (w,x,y,z) -> (w,-x,y,-z)
    q = np.array([0.8, 0.1, 0.3, np.sqrt(1 - 0.64 - 0.01 - 0.09)])  # ours, scalar-first
    out = xr.matrix_to_quat(xr.local_rotation_out(rotations.quat_to_matrix(q)))
    assert same_quat(out, [-q[1], q[2], -q[3], q[0]])


def test_unity_examples():
    u = get_convention("unity")
    # Unity is left-handed, Y up, +Z forward: (x, y, z) -> ours (x, z, y)
    assert np.allclose(u.position_in([0.3, 1.6, 2.0]), [0.3, 2.0, 1.6])
    # the same headset pose in Unity and OpenXR gives the same joint
    xr = get_convention("openxr")
    assert np.allclose(u.pose_in([0, 0, 0], [0, 0, 0, 1])[0], xr.pose_in([0, 0, 0], [0, 0, 0, 1])[0])
    # Quaternion.Euler(0, 90, 0) = (0, 0.7071, 0, 0.7071) turns Vector3.forward into Vector3.right: ours +x
    R, _ = u.pose_in([0, 0, 0], [0, S2, 0, S2])
    assert np.allclose(R[:, 2], [1, 0, 0]) and np.allclose(R[:, 1], [0, 0, 1])
    # the rest body faces Unity -Z (its forward is our -y = Unity -Z): 180 deg about Y
    assert same_quat(u.matrix_to_quat(u.rotation_out(Y_UP_TO_Z_UP)), [0, 1, 0, 0])
    # local rotations follow the usual SMPL -> Unity rule: quaternion (x, y, z, w) -> (x, -y, -z, w)
    q = np.array([0.8, 0.1, 0.3, np.sqrt(1 - 0.64 - 0.01 - 0.09)])  # ours, scalar-first
    out = u.matrix_to_quat(u.local_rotation_out(rotations.quat_to_matrix(q)))
    assert same_quat(out, [q[1], -q[2], -q[3], q[0]])
    # and rest offsets mirror x: the left hip (ours +x, the body's left) is at Unity -x
    assert np.allclose(u.offsets_out([[0.06, -0.09, 0.0]]), [[-0.06, -0.09, 0.0]])


def test_zup_is_ours():
    z = get_convention("zup")
    R = random_rotations(5, 4)
    assert np.allclose(z.rotation_in(R), R) and np.allclose(z.local_rotation_out(R), R)
    assert np.allclose(z.quat_to_matrix([S2, 0, 0, S2]), rotations.rot_z(90.0))  # scalar-first on the wire


def test_unknown_convention_names_the_known_ones():
    with pytest.raises(ValueError, match="openxr, unity, zup"):
        get_convention("unreal")


def test_fast_quaternions_match_the_core():
    R = np.concatenate(
        [random_rotations(500, 5), [np.diag([-1.0, 1, -1]), np.diag([1.0, -1, -1]), np.eye(3)]]
    )
    q = rotations.matrix_to_quat(R)
    assert np.allclose(matrix_to_quat(R), q, atol=1e-12)
    assert np.allclose(quat_to_matrix(q), R, atol=1e-12)


@pytest.mark.parametrize("name", list(CONVENTIONS))
def test_folded_conversions_equal_the_step_by_step_ones(name):
    """The live fast paths (one linear map each) give the numbers of the conversions they fold."""
    c = get_convention(name)
    R = random_rotations(66, 9)
    wire = c.matrix_to_quat(R[:3])
    assert np.allclose(c.device_rotations_in(wire), c.rotation_in(c.quat_to_matrix(wire)), atol=1e-14)
    local = R.reshape(3, 22, 3, 3)
    step_by_step = c.matrix_to_quat(
        np.concatenate([c.rotation_out(local[:, :1]), c.local_rotation_out(local[:, 1:])], axis=1)
    )
    assert np.allclose(c.body_quats_out(local), step_by_step, atol=1e-14)
