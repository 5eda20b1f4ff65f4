"""Ground plane and foot contacts in the gravity-view frame.

The gravity-view frame has Y up with the camera at the origin, so the ground is a plane y = ground_y
(ground_y < 0: the camera is above it). A foot joint standing flat sits ``clearance`` above the
ground: ``sole_height`` for the foot (toe) joints, more for the ankles (read off the rest skeleton).
"""
from __future__ import annotations

from dataclasses import replace

import torch
from torch import Tensor

from .motion import Motion
from .skeleton import SKELETON, rest_joints

CONTACT_JOINTS = list(SKELETON.contact_joints)   # left_ankle, left_foot, right_ankle, right_foot


def foot_clearance(scales: Tensor | None = None) -> Tensor:
    """Height of each contact joint above the ground when standing flat in the rest pose.
    scales: (B, 4) or None -> (B, 4) or (4,) metres."""
    y = rest_joints(scales)[..., CONTACT_JOINTS, 1]                           # (..., 4)
    return y - y.amin(-1, keepdim=True) + SKELETON.sole_height


def masked_quantile(x: Tensor, mask: Tensor, q: float) -> Tensor:
    """Per-row quantile of the masked entries (lower interpolation). x, mask: (B, N) -> (B,);
    rows with no entry give NaN."""
    big = torch.finfo(x.dtype).max
    s = x.masked_fill(~mask, big).sort(-1).values
    n = mask.sum(-1)
    idx = ((n - 1).clamp(min=0).to(x.dtype) * q).floor().long()
    out = s.gather(-1, idx[:, None])[:, 0]
    return torch.where(n > 0, out, torch.full_like(out, float("nan")))


def estimate_ground(joints: Tensor, contacts: Tensor | None = None, scales: Tensor | None = None,
                    q: float = 0.2) -> Tensor:
    """Ground height y of each motion, robust to noise and to frames in the air.

    joints: (B, T, 22, 3) gravity-view positions; contacts: (B, T, 4) in [0, 1] or None;
    scales: (B, 4) bone scales (for the ankles' clearance). Returns (B,).
    With contacts: a low quantile of the contact joints' heights minus their clearance. Without
    (or for a motion with no contact at all): the same quantile of each frame's lowest foot.
    """
    B, T, J, _ = joints.shape
    clear = foot_clearance(scales).to(joints)
    sole = joints[..., CONTACT_JOINTS, 1] - clear.reshape(-1, 1, 4)           # (B, T, 4)
    lowest = masked_quantile(sole.amin(-1), torch.ones(B, T, dtype=torch.bool, device=joints.device), q)
    if contacts is None:
        return lowest
    on = masked_quantile(sole.reshape(B, -1), (contacts > 0.5).reshape(B, -1), q)
    return torch.where(torch.isnan(on), lowest, on)


def foot_contacts(feet: Tensor, fps: float, floor: Tensor | None = None,
                  height_tol: float = 0.05, speed_tol: float = 0.35) -> Tensor:
    """Contacts from foot height and speed. feet: (B, T, 4, 3) Y up; floor: (B, 4) or (4,) height of
    each joint when it rests on the ground (None: each joint's 5 % height quantile over the clip).
    A joint is in contact when it is within ``height_tol`` m of its floor height and moves
    horizontally slower than ``speed_tol`` m/s. Returns (B, T, 4) float 0/1."""
    B, T, _, _ = feet.shape
    if floor is None:
        floor = feet[..., 1].quantile(0.05, dim=1)                              # (B, 4)
    low = feet[..., 1] - floor.to(feet).reshape(-1, 1, 4) < height_tol
    if T < 2:
        return low.to(feet.dtype)
    xz = feet[..., [0, 2]]
    vel = torch.cat([xz[:, 1:2] - xz[:, :1], (xz[:, 2:] - xz[:, :-2]) / 2, xz[:, -1:] - xz[:, -2:-1]], 1)
    slow = vel.norm(dim=-1) * fps < speed_tol
    return (low & slow).to(feet.dtype)


def to_world(motion_gv: Motion, ground_y: Tensor) -> Motion:
    """Shift a gravity-view motion so its ground is at y = 0: the camera then sits at -ground_y
    (``camera_height``: the mean over the batch, one camera films every person). ground_y: (B,)."""
    shift = torch.zeros_like(motion_gv.root_pos[:, :1])                       # (B, 1, 3)
    shift[..., 1] = ground_y.to(shift).reshape(-1, 1)
    return replace(motion_gv, root_pos=motion_gv.root_pos - shift, camera_height=float(-ground_y.mean()))


def motion_contacts(joints_world: Tensor, scales: Tensor, fps: float) -> Tensor:
    """Contacts of a world-frame motion (ground at 0). joints_world: (B, T, 22, 3), scales (B, 4)
    -> (B, T, 4)."""
    return foot_contacts(joints_world[..., CONTACT_JOINTS, :], fps, floor=foot_clearance(scales))
