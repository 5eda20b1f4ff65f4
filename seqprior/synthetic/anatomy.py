"""Joint-angle sign conventions, arm and spine rotations, two-bone leg IK and human joint limits.

The body faces +Z with its left side at +X; leg bones point -Y and arm bones +-X at rest (T-pose).
Signs, checked with FK in tests/test_synthetic.py:
``hip_flexion(a > 0)`` swings the knee forward (+Z); ``knee_flexion(a > 0)`` moves the ankle back (-Z);
``elbow_flexion(a > 0)`` moves the hand of a hanging arm forward; ``spine_rotation`` pitch > 0 leans the
chest forward, yaw > 0 turns the face towards +X. Right-side rotations are the mirrors
(``M R M``, M = diag(-1, 1, 1)) of left-side ones.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import Tensor

from ..rotations import axis_rotation, matrix_to_axis_angle, rotation_between
from ..skeleton import SKELETON

KNEE_MAX = math.radians(145.0)   # IK never flexes the knee beyond this
ELBOW_MAX = math.radians(150.0)


def mirror(R: Tensor) -> Tensor:
    """Left/right mirror of a local rotation (x -> -x). (..., 3, 3) -> (..., 3, 3)."""
    M = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=R.dtype, device=R.device))
    return M @ R @ M


def hip_flexion(angle: Tensor) -> Tensor:
    """Thigh swings forward for angle > 0 (a negative turn about X). (...,) -> (..., 3, 3)."""
    return axis_rotation("X", -angle)


def knee_flexion(angle: Tensor) -> Tensor:
    """Shank swings backward for angle > 0. (...,) -> (..., 3, 3)."""
    return axis_rotation("X", angle)


def elbow_flexion(angle: Tensor, side: float = 1.0) -> Tensor:
    """Forearm bends forward (arm hanging) for angle > 0; side +1 left, -1 right. (...,) -> (..., 3, 3)."""
    return axis_rotation("Y", -side * angle)


def spine_rotation(angles: Tensor) -> Tensor:
    """(..., 3) = (pitch forward, yaw towards +X, roll) -> (..., 3, 3) = Ry(yaw) Rx(pitch) Rz(roll)."""
    return axis_rotation("Y", angles[..., 1]) @ axis_rotation("X", angles[..., 0]) @ axis_rotation("Z", angles[..., 2])


def arm_direction(flex: Tensor, abd: Tensor) -> Tensor:
    """Left upper-arm direction: from hanging down, abducted sideways by ``abd`` then swung forward by
    ``flex`` (radians). (...,), (...,) -> (..., 3); the right arm is its mirror (x -> -x)."""
    return torch.stack([torch.sin(abd), -torch.cos(abd) * torch.cos(flex), torch.cos(abd) * torch.sin(flex)], -1)


def left_shoulder(direction: Tensor, twist: Tensor) -> Tensor:
    """Left shoulder local rotation pointing the upper arm along ``direction`` (parent frame), by the
    shortest turn from hanging down, whose elbow then flexes forward; ``twist`` < 0 rotates the arm
    outwards about its own axis. (..., 3), (...,) -> (..., 3, 3)."""
    down = torch.tensor([0.0, -1.0, 0.0], dtype=direction.dtype, device=direction.device).expand_as(direction)
    hang = axis_rotation("Z", torch.full_like(twist, -math.pi / 2))    # rest +X bone -> down, Z stays forward
    return rotation_between(down, direction) @ hang @ axis_rotation("X", twist)


def _frame(a: Tensor, b: Tensor) -> Tensor:
    """Orthonormal frame (columns): a, the part of b orthogonal to a, their cross. (..., 3) x2 -> (..., 3, 3)."""
    e1 = F.normalize(a, dim=-1, eps=1e-9)
    e2 = F.normalize(b - (b * e1).sum(-1, keepdim=True) * e1, dim=-1, eps=1e-9)
    return torch.stack([e1, e2, torch.cross(e1, e2, dim=-1)], dim=-1)


def knee_angle_for_distance(dist: Tensor, thigh: Tensor, shank: Tensor) -> Tensor:
    """Knee flexion (about X, >= 0) putting the ankle at ``dist`` from the hip; clamped to [0, KNEE_MAX].
    dist (...,), thigh/shank (..., 3) the knee and ankle bone offsets -> (...,)."""
    k, a = thigh, shank
    m = 0.5 * (dist ** 2 - (k * k).sum(-1) - (a * a).sum(-1)) - k[..., 0] * a[..., 0]
    P = k[..., 1] * a[..., 1] + k[..., 2] * a[..., 2]        # k . Rx(phi) a = kx ax + P cos phi + Q sin phi
    Q = k[..., 2] * a[..., 1] - k[..., 1] * a[..., 2]
    rho = torch.sqrt(P * P + Q * Q)
    phi = torch.atan2(Q, P) + torch.acos((m / rho).clamp(-1.0, 1.0))   # the flexing branch
    return phi.clamp(0.0, KNEE_MAX)


def leg_reach(thigh: Tensor, shank: Tensor, knee: float) -> Tensor:
    """Hip-to-ankle distance with the knee flexed by ``knee`` rad. (..., 3) x2 -> (...,)."""
    knee_t = torch.full(thigh.shape[:-1], knee, dtype=thigh.dtype, device=thigh.device)
    return (thigh + (knee_flexion(knee_t) @ shank[..., None])[..., 0]).norm(dim=-1)


def leg_ik(hip: Tensor, ankle: Tensor, pole: Tensor, pelvis: Tensor, thigh: Tensor, shank: Tensor,
           foot: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Analytic two-bone IK: hip, knee, ankle LOCAL rotations putting the ankle joint at ``ankle`` with the
    knee towards ``pole`` and the foot's global orientation ``foot``.

    hip, ankle, pole: (..., 3) world; pelvis: (..., 3, 3) global rotation of the hip's parent;
    thigh, shank: (..., 3) knee and ankle bone offsets; foot: (..., 3, 3). Returns three (..., 3, 3).
    """
    phi = knee_angle_for_distance((ankle - hip).norm(dim=-1), thigh, shank)
    R_knee = knee_flexion(phi)
    leg_local = thigh + (R_knee @ shank[..., None])[..., 0]               # hip -> ankle in the hip frame
    fwd_local = torch.zeros_like(leg_local)
    fwd_local[..., 2] = 1.0                                              # the knee bends towards local +Z
    G_hip = _frame(ankle - hip, pole) @ _frame(leg_local, fwd_local).transpose(-1, -2)
    G_knee = G_hip @ R_knee
    return pelvis.transpose(-1, -2) @ G_hip, R_knee, G_knee.transpose(-1, -2) @ foot


# Joint limits: (joint name, maximum rotation angle in degrees) for ball joints; knee and elbow are hinges
# checked by flexion range and off-axis angle.
BALL_LIMITS = (("left_hip", 140), ("right_hip", 140), ("spine1", 45), ("spine2", 45), ("spine3", 45),
               ("left_ankle", 65), ("right_ankle", 65), ("neck", 60), ("head", 60), ("left_collar", 40),
               ("right_collar", 40), ("left_shoulder", 170), ("right_shoulder", 170),
               ("left_wrist", 90), ("right_wrist", 90))
HINGES = (("left_knee", 0, 1.0, 150), ("right_knee", 0, 1.0, 150),   # (name, axis, sign of flexion, max deg)
          ("left_elbow", 1, -1.0, 150), ("right_elbow", 1, 1.0, 150))


def joint_limit_violations(rot: Tensor, tol_deg: float = 2.0) -> Tensor:
    """Per joint-frame limit violation flags for the limited joints.
    rot (..., 22, 3, 3) local rotations -> (..., len(BALL_LIMITS) + len(HINGES)) bool."""
    tol = math.radians(tol_deg)
    aa = matrix_to_axis_angle(rot)                                       # (..., J, 3)
    out = []
    for name, deg in BALL_LIMITS:
        out.append(aa[..., SKELETON.index(name), :].norm(dim=-1) > math.radians(deg) + tol)
    for name, axis, sign, deg in HINGES:
        v = aa[..., SKELETON.index(name), :]
        flex = sign * v[..., axis]
        off_axis = (v.norm(dim=-1) ** 2 - v[..., axis] ** 2).clamp(min=0).sqrt()
        out.append((flex < -tol) | (flex > math.radians(deg) + tol) | (off_axis > math.radians(15)))
    return torch.stack(out, dim=-1)
