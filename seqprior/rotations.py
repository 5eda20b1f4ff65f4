"""Rotation maths, pure and batched.

Convention (stated once, used everywhere): rotation matrices act on COLUMN vectors,
``v_parent = R @ v_child``. The 6D representation (Zhou et al. 2019) is the first two
COLUMNS of R, concatenated: ``r6 = [R[..., :, 0], R[..., :, 1]]`` -> (..., 6).
Quaternions are (w, x, y, z) (kornia's order); axis-angle is a 3-vector, angle = norm.
USD composes ROW vectors, so its matrices are the transposes of ours (see ``usd_export``).
"""
from __future__ import annotations

import math

import kornia.geometry.conversions as kc
import torch
from torch import Tensor


def _check_last(x: Tensor, *dims: int, name: str) -> None:
    if tuple(x.shape[-len(dims):]) != dims:
        raise ValueError(f"{name}: expected trailing shape {dims}, got {tuple(x.shape)}")


def rot6d_to_matrix(r6: Tensor) -> Tensor:
    """Gram-Schmidt of the two columns. (..., 6) -> (..., 3, 3); any non-degenerate input gives a rotation."""
    _check_last(r6, 6, name="rot6d_to_matrix")
    a1, a2 = r6[..., :3], r6[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1, eps=1e-8)
    b2 = torch.nn.functional.normalize(a2 - (b1 * a2).sum(-1, keepdim=True) * b1, dim=-1, eps=1e-8)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)  # columns


def matrix_to_rot6d(R: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 6): first two columns."""
    _check_last(R, 3, 3, name="matrix_to_rot6d")
    return torch.cat([R[..., :, 0], R[..., :, 1]], dim=-1)


def quaternion_to_matrix(q: Tensor) -> Tensor:
    """(..., 4) wxyz -> (..., 3, 3). Normalises q first."""
    _check_last(q, 4, name="quaternion_to_matrix")
    q = torch.nn.functional.normalize(q, dim=-1)
    return kc.quaternion_to_rotation_matrix(q)


def matrix_to_quaternion(R: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 4) wxyz with w >= 0 (a canonical sign, so no 360-degree flips)."""
    _check_last(R, 3, 3, name="matrix_to_quaternion")
    q = kc.rotation_matrix_to_quaternion(R.contiguous())
    return torch.where(q[..., :1] < 0, -q, q)


def axis_angle_to_matrix(aa: Tensor) -> Tensor:
    """(..., 3) -> (..., 3, 3) (Rodrigues, kornia)."""
    _check_last(aa, 3, name="axis_angle_to_matrix")
    shape = aa.shape[:-1]
    return kc.axis_angle_to_rotation_matrix(aa.reshape(-1, 3)).reshape(*shape, 3, 3)


def matrix_to_axis_angle(R: Tensor) -> Tensor:
    """(..., 3, 3) -> (..., 3), angle in [0, pi]."""
    _check_last(R, 3, 3, name="matrix_to_axis_angle")
    shape = R.shape[:-2]
    return kc.rotation_matrix_to_axis_angle(R.reshape(-1, 3, 3).contiguous()).reshape(*shape, 3)


def euler_to_matrix(angles: Tensor, order: str) -> Tensor:
    """Intrinsic Euler angles in radians applied in ``order`` (e.g. "ZYX": R = Rz @ Ry @ Rx),
    the BVH convention. (..., 3) with angles[..., i] about axis order[i] -> (..., 3, 3)."""
    _check_last(angles, 3, name="euler_to_matrix")
    if sorted(order.upper()) != ["X", "Y", "Z"]:
        raise ValueError(f"euler_to_matrix: bad axis order {order!r}")
    R = None
    for i, axis in enumerate(order.upper()):
        Ri = axis_rotation(axis, angles[..., i])
        R = Ri if R is None else R @ Ri
    return R


def matrix_to_euler(R: Tensor, order: str) -> Tensor:
    """The inverse of ``euler_to_matrix`` for the six orders of three distinct axes: (..., 3, 3) ->
    (..., 3) radians, the middle angle in [-pi/2, pi/2] (at +-pi/2, gimbal lock, the first and last
    axes turn together and their split is arbitrary)."""
    _check_last(R, 3, 3, name="matrix_to_euler")
    if sorted(order.upper()) != ["X", "Y", "Z"]:
        raise ValueError(f"matrix_to_euler: bad axis order {order!r}")
    i, j, k = ("XYZ".index(a) for a in order.upper())
    sign = 1.0 if (j - i) % 3 == 1 else -1.0                          # an even permutation of X, Y, Z
    b = torch.asin((sign * R[..., i, k]).clamp(-1.0, 1.0))
    a = torch.atan2(-sign * R[..., j, k], R[..., k, k])
    c = torch.atan2(-sign * R[..., i, j], R[..., i, i])
    return torch.stack([a, b, c], -1)


def continuous_quaternions(q: Tensor) -> Tensor:
    """Quaternions along time made sign-continuous: each sample (or its negative, the same rotation)
    taken on the side of the one before, so that interpolating between consecutive samples (a viewer
    between time codes, an animation package's curves) turns the short way. A joint held near a half
    turn (USD's hip frames) flips sign from frame to frame when every sample is taken with w >= 0.
    (T, ..., 4) -> (T, ..., 4); the first sample keeps its sign."""
    _check_last(q, 4, name="continuous_quaternions")
    if q.shape[0] < 2:
        return q
    step = torch.where((q[1:] * q[:-1]).sum(-1, keepdim=True) < 0, -1.0, 1.0).to(q.dtype)   # (T-1, ..., 1)
    return q * torch.cat([torch.ones_like(step[:1]), step]).cumprod(0)


def wrap_angle(a: Tensor) -> Tensor:
    """Angles (radians) wrapped into [-pi, pi), elementwise."""
    return torch.remainder(a + math.pi, 2 * math.pi) - math.pi


def continuous_euler(angles: Tensor) -> Tensor:
    """Euler angles along time (``matrix_to_euler``'s, any of its orders) made continuous, the Euler
    filter of animation packages: of each frame's two triples for the same rotation, (a, b, c) and
    (a + pi, pi - b, c + pi), each angle shifted by whole turns to the nearest of the frame before's,
    the one nearer to that frame's is kept. So no channel jumps by a turn, or by a half turn where the
    middle angle passes +-pi/2 (curves through such a jump spin the joint between frames, and any
    filter on them breaks the pose). (T, ..., 3) radians -> (T, ..., 3); the first frame stays."""
    _check_last(angles, 3, name="continuous_euler")
    if angles.shape[0] < 2:
        return angles
    out = [angles[0]]
    for x in angles[1:]:
        prev = out[-1]
        alt = torch.stack([x[..., 0] + math.pi, math.pi - x[..., 1], x[..., 2] + math.pi], -1)
        x, alt = prev + wrap_angle(x - prev), prev + wrap_angle(alt - prev)   # whole turns to prev
        nearer = (alt - prev).square().sum(-1, keepdim=True) < (x - prev).square().sum(-1, keepdim=True)
        out.append(torch.where(nearer, alt, x))
    return torch.stack(out)


def axis_rotation(axis: str, angle: Tensor) -> Tensor:
    """Rotation about a principal axis. angle (...,) radians -> (..., 3, 3)."""
    c, s = torch.cos(angle), torch.sin(angle)
    o, z = torch.ones_like(angle), torch.zeros_like(angle)
    rows = {
        "X": [o, z, z, z, c, -s, z, s, c],
        "Y": [c, z, s, z, o, z, -s, z, c],
        "Z": [c, -s, z, s, c, z, z, z, o],
    }[axis.upper()]
    return torch.stack(rows, dim=-1).reshape(*angle.shape, 3, 3)


def rotation_between(a: Tensor, b: Tensor) -> Tensor:
    """Smallest rotation taking direction a to direction b. (..., 3), (..., 3) -> (..., 3, 3).
    Antiparallel inputs get a half turn about an axis perpendicular to a."""
    a = torch.nn.functional.normalize(a, dim=-1, eps=1e-9)
    b = torch.nn.functional.normalize(b, dim=-1, eps=1e-9)
    v = torch.cross(a, b, dim=-1)
    c = (a * b).sum(-1, keepdim=True)
    # a perpendicular fallback axis for c ~ -1
    ref = torch.where(a[..., :1].abs() < 0.9, torch.tensor([1.0, 0, 0], dtype=a.dtype, device=a.device),
                      torch.tensor([0, 1.0, 0], dtype=a.dtype, device=a.device))
    perp = torch.nn.functional.normalize(torch.cross(a, ref, dim=-1), dim=-1)
    anti = c < -1 + 1e-6
    angle = torch.atan2(v.norm(dim=-1, keepdim=True), c)
    axis = torch.where(anti, perp, torch.nn.functional.normalize(v, dim=-1, eps=1e-12))
    return axis_angle_to_matrix(axis * angle)


def geodesic_angle(R1: Tensor, R2: Tensor) -> Tensor:
    """Angle of R1^T R2 in radians. (..., 3, 3) x2 -> (...,)."""
    tr = (R1.transpose(-1, -2) @ R2).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.acos(((tr - 1) / 2).clamp(-1 + 1e-7, 1 - 1e-7))


def yaw_matrix(yaw: Tensor) -> Tensor:
    """Rotation about +Y (up). (...,) radians -> (..., 3, 3)."""
    return axis_rotation("Y", yaw)
