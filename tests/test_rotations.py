"""Rotation maths: float64 round trips, orthonormality of any 6D input, finite gradients, convention."""
import math

import pytest
import torch

from seqprior.rotations import (axis_angle_to_matrix, continuous_euler, continuous_quaternions, euler_to_matrix,
                                geodesic_angle, matrix_to_axis_angle, matrix_to_euler, matrix_to_quaternion,
                                matrix_to_rot6d, quaternion_to_matrix, rot6d_to_matrix, rotation_between)

G = torch.Generator().manual_seed(0)


def random_rotations(n: int) -> torch.Tensor:
    return quaternion_to_matrix(torch.randn(n, 4, generator=G, dtype=torch.float64))


def test_rot6d_roundtrip_float64():
    R = random_rotations(500)
    assert torch.allclose(rot6d_to_matrix(matrix_to_rot6d(R)), R, atol=1e-12)


def test_any_6d_gives_a_rotation():
    R = rot6d_to_matrix(torch.randn(1000, 6, generator=G, dtype=torch.float64) * 10)
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert torch.allclose(R.transpose(-1, -2) @ R, eye, atol=1e-10)
    assert torch.allclose(torch.linalg.det(R), torch.ones(1000, dtype=torch.float64), atol=1e-10)


def test_6d_is_first_two_columns():
    R = random_rotations(3)
    r6 = matrix_to_rot6d(R)
    assert torch.equal(r6[:, :3], R[:, :, 0]) and torch.equal(r6[:, 3:], R[:, :, 1])


def test_quaternion_and_axis_angle_roundtrips():
    R = random_rotations(500)
    q = matrix_to_quaternion(R)
    assert (q[:, 0] >= 0).all()                                   # canonical sign: no flips
    assert torch.allclose(quaternion_to_matrix(q), R, atol=1e-9)
    aa = matrix_to_axis_angle(R)
    assert torch.allclose(axis_angle_to_matrix(aa), R, atol=1e-6)


def test_column_vector_convention():
    R = axis_angle_to_matrix(torch.tensor([0.0, 0.0, math.pi / 2], dtype=torch.float64))
    x = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64)
    assert torch.allclose(R @ x, torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64), atol=1e-12)


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_matrix_to_euler_round_trip_float64(order):
    a = (torch.rand(200, 3, generator=G, dtype=torch.float64) * 2 - 1) * torch.tensor([3.1, 1.5, 3.1])
    R = euler_to_matrix(a, order)
    assert torch.allclose(matrix_to_euler(R, order), a, atol=1e-9)           # middle angle within +-pi/2
    any_R = axis_angle_to_matrix(torch.randn(200, 3, generator=G, dtype=torch.float64))
    assert torch.allclose(euler_to_matrix(matrix_to_euler(any_R, order), order), any_R, atol=1e-9)
    with pytest.raises(ValueError):
        matrix_to_euler(R, "XXY")


def test_euler_intrinsic_order():
    a = torch.tensor([0.3, -0.5, 1.1], dtype=torch.float64)
    Rz = axis_angle_to_matrix(torch.tensor([0, 0, 0.3], dtype=torch.float64))
    Ry = axis_angle_to_matrix(torch.tensor([0, -0.5, 0], dtype=torch.float64))
    Rx = axis_angle_to_matrix(torch.tensor([1.1, 0, 0], dtype=torch.float64))
    assert torch.allclose(euler_to_matrix(a, "ZYX"), Rz @ Ry @ Rx, atol=1e-12)
    with pytest.raises(ValueError):
        euler_to_matrix(a, "ZZX")


def test_rotation_between_including_antiparallel():
    a = torch.randn(200, 3, generator=G, dtype=torch.float64)
    b = torch.randn(200, 3, generator=G, dtype=torch.float64)
    b[0] = -a[0]
    R = rotation_between(a, b)
    out = (R @ a[..., None])[..., 0]
    assert torch.allclose(torch.nn.functional.normalize(out, dim=-1), torch.nn.functional.normalize(b, dim=-1),
                          atol=1e-6)


def test_finite_gradients_including_near_degenerate():
    r6 = torch.randn(64, 6, generator=G, dtype=torch.float64)
    r6[0, 3:] = r6[0, :3] * 2 + 1e-6                               # nearly parallel columns
    r6.requires_grad_(True)
    R = rot6d_to_matrix(r6)
    geodesic_angle(R, random_rotations(64)).sum().backward()
    assert torch.isfinite(r6.grad).all()
    assert torch.autograd.gradcheck(rot6d_to_matrix, (torch.randn(4, 6, dtype=torch.float64, requires_grad=True),))


def test_shape_checks():
    with pytest.raises(ValueError):
        rot6d_to_matrix(torch.zeros(3, 5))
    with pytest.raises(ValueError):
        matrix_to_rot6d(torch.zeros(3, 3, 2))


def test_continuous_quaternions_turn_the_short_way():
    T = 200
    t = torch.linspace(0, 8 * math.pi, T, dtype=torch.float64)
    axis = torch.nn.functional.normalize(torch.tensor([0.3, 1.0, -0.2], dtype=torch.float64), dim=0)
    spin = axis_angle_to_matrix(t[:, None] * axis)                                 # four turns
    wobble = axis_angle_to_matrix((math.pi + 0.2 * torch.sin(t))[:, None] * axis)  # about a half turn
    R = torch.stack([spin, wobble], 1)                                             # (T, 2, 3, 3)
    q = matrix_to_quaternion(R)
    assert ((q[1:] * q[:-1]).sum(-1) < 0).any(0).all()          # with w >= 0 both flip between frames
    c = continuous_quaternions(q)
    assert ((c[1:] * c[:-1]).sum(-1) > 0).all()
    assert torch.allclose(quaternion_to_matrix(c), R, atol=1e-9)
    assert torch.equal(c[0], q[0]) and torch.equal(continuous_quaternions(q[:1]), q[:1])


@pytest.mark.parametrize("order", ["ZYX", "XYZ", "YZX"])
def test_continuous_euler_no_jumps_same_rotations(order):
    T = 300
    t = torch.linspace(0, 1, T, dtype=torch.float64)
    # two turns about the first axis, the middle angle out past pi/2 and back, a wobble on the last
    a = torch.stack([4 * math.pi * t, 2.4 * torch.sin(math.pi * t), 0.5 * torch.sin(6 * math.pi * t)], -1)
    R = euler_to_matrix(a, order)
    raw = matrix_to_euler(R, order)
    assert (raw[1:] - raw[:-1]).abs().max() > 3                 # wrapped and switched branch
    c = continuous_euler(raw[:, None])[:, 0]                    # (T, 1, 3): batch dimensions pass through
    assert (c[1:] - c[:-1]).abs().max() < 0.2
    assert torch.allclose(euler_to_matrix(c, order), R, atol=1e-9)
    assert torch.allclose(c, a, atol=1e-6)                      # the path it came from
    assert torch.equal(continuous_euler(raw[:1]), raw[:1]) and continuous_euler(raw[:0]).shape == (0, 3)
    with pytest.raises(ValueError):
        continuous_euler(raw[..., :2])
