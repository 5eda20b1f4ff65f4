"""The refinement's last stage on bone directions instead of joint rotations.

The prior's motion is already close to the answer; what the 2D corrects is where each bone points,
where the body is and which way it faces. Written in those terms the joints are one product with a
constant ancestor matrix, ``pos = root + R @ (A @ (lengths * directions))``, so a step costs a few
whole-clip tensor operations instead of FK's chain of 21 rotation products (forward and backward),
and bone lengths stay exact. What the 2D does not show, each bone's twist, is kept from the prior:
the final rotations are the prior's, re-aimed at the solved joints (``bvh.reaimed_rotations``).

An option (``ReconstructConfig.refine_bones``), not the default: 2.5 x faster, as accurate per frame,
but the whole-clip trajectory (WA-MPJPE) came out worse on several benchmark clips (README).

Frames: gravity-view world, column vectors. ``R`` (B, T, 3, 3) is the body's root orientation; bone
directions are unit vectors in the root's frame, so facing and lean stay one joint's change.
"""
from __future__ import annotations

from functools import lru_cache

import torch
from torch import Tensor

from .bvh import reaimed_rotations
from .camera import Camera
from .fit import (FitConfig, JointTargets, _adam, _scale_logits, _scales, floor_penalty, joint_target_penalty,
                  reprojection, smoothness)
from .ground import estimate_ground, foot_clearance
from .keypoint_formats import KeypointFormat
from .motion import Motion
from .rotations import matrix_to_rot6d, rot6d_to_matrix
from .skeleton import NUM_JOINTS, PARENTS, scaled_offsets


ROOT_ANCHOR = 4.0   # the anchor on the root orientation's 6D, in bones' worth (1: 12 held-out 4 s segments, WA
                    # with the legs hidden 100.5 -> 98.9 mm at 4, fast trained-on clips 114.3 -> 112.1)


@lru_cache(maxsize=None)
def ancestor_matrix() -> Tensor:
    """(22, 21): A[j, b] = 1 where bone b (the one ending at joint b + 1) lies on the chain from the
    root to joint j, so root-relative joints are ``A @ bones``."""
    A = torch.zeros(NUM_JOINTS, NUM_JOINTS - 1)
    for j in range(1, NUM_JOINTS):
        k = j
        while k > 0:
            A[j, k - 1] = 1.0
            k = PARENTS[k]
    return A


def unit(v: Tensor) -> Tensor:
    """v / |v| over the last axis (written out: ``linalg.vector_norm`` of a length-3 axis is slow on CPU)."""
    return v * v.square().sum(-1, keepdim=True).clamp(min=1e-12).rsqrt()


def bone_lengths(scales: Tensor) -> Tensor:
    """(B, 4) bone scales -> (B, 21) lengths of the bones ending at joints 1..21, in metres."""
    return scaled_offsets(scales)[:, 1:].square().sum(-1).sqrt()


def body_directions(start: Motion) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """A motion's root orientations R0 (B, T, 3, 3), its unit bone directions in the root's frame
    (B, T, 21, 3), and its joints and global rotations (B, T, 22, 3), (B, T, 22, 3, 3)."""
    pos, glob = start.fk()
    R0t = glob[..., 0, :, :].transpose(-1, -2)
    bones = pos[..., 1:, :] - pos[..., list(PARENTS[1:]), :]
    return glob[..., 0, :, :], unit((R0t[:, :, None] @ bones[..., None])[..., 0]), pos, glob


def point_matrix(on: list[int]) -> Tensor:
    """(22 + K, 21): ``ancestor_matrix`` rows of the joints, then of the joints ``on`` (K,) that the
    markers ride on, so one product places every joint and marker."""
    A = ancestor_matrix()
    return torch.cat([A, A[on]])


def place_points(root: Tensor, R: Tensor, lengths: Tensor, dirs: Tensor, M: Tensor, extra: Tensor) -> Tensor:
    """World points ``M @ bones + extra`` of a body. root (B, T, 3), R (B, T, 3, 3) root orientation,
    lengths (B, 21), dirs (B, T, 21, 3) unit, in the root's frame, M (N, 21) (``point_matrix``), extra
    (B, T, N, 3) offsets in the root's frame -> (B, T, N, 3)."""
    B, T, _, _ = dirs.shape
    bones = (lengths[:, None, :, None] * dirs).permute(2, 0, 1, 3).reshape(NUM_JOINTS - 1, -1)
    pts = (M.to(bones) @ bones).reshape(-1, B, T, 3).permute(1, 2, 0, 3) + extra     # one product for all frames
    return pts @ R.transpose(-1, -2) + root[:, :, None]                          # R p + root, row form


def fit_bones(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig, start: Motion,
              anchor_weight: float | Tensor, targets: JointTargets | None, sigma_px: Tensor) -> Motion:
    """Stage 2 of a fit from an initial motion, on bone directions: per frame the root position, root
    orientation and 21 bone directions, and the bone scales and ground height, under the fit's robust
    reprojection, velocity, acceleration, bone-scale and floor terms (``cfg``), anchored to ``start``
    (gravity-view, at the keypoints' frames and rate) by ``anchor_weight`` (a number or (B, T, 22))
    times the squared change of each unit bone direction (of the root's 6D for joint 0) and pulled to
    ``targets``. kp (B, T, K, 3), sigma_px (B,). Returns a gravity-view Motion."""
    R0, dir0, pos0, glob0 = body_directions(start)
    on = list(fmt.joints)
    overall = start.scales[:, :1]
    off = fmt.offsets_tensor(kp.dtype) * overall[:, None, None]                     # (B, 1, K, 3)
    R0t = R0.transpose(-1, -2)[:, :, None]
    marker_off = (R0t @ glob0[..., on, :, :] @ off[..., None])[..., 0]             # (B, T, K, 3) root frame
    M, extra = point_matrix(on), torch.cat([torch.zeros_like(pos0), marker_off], -2)
    r60 = matrix_to_rot6d(R0)
    root, r6, dirs = pos0[..., 0, :].clone(), r60.clone(), dir0.clone()
    logits = _scale_logits(start.scales)
    ground = estimate_ground(pos0, None, start.scales)
    params = [p.requires_grad_(True) for p in (root, r6, dirs, logits, ground)]
    aw = torch.as_tensor(anchor_weight, dtype=kp.dtype).expand(*pos0.shape[:3])     # (B, T, 22)
    # the feet's clearance at the start's scales, once (the rotations' stage recomputes it every step)
    clearance, norm, fps = foot_clearance(start.scales), kp[..., 2].sum().clamp(min=1.0), float(start.fps)

    def body() -> tuple[Tensor, Tensor, Tensor, Tensor]:
        scales, R = _scales(logits, overall), rot6d_to_matrix(r6)
        u = unit(dirs)
        pts = place_points(root, R, bone_lengths(scales), u, M, extra)
        return pts[..., :NUM_JOINTS, :], pts[..., NUM_JOINTS:, :], u, scales

    def loss() -> Tensor:
        pos, markers, u, scales = body()
        vel, acc = smoothness(pos, fps)
        anchor = ((aw[..., 1:] * (u - dir0).square().sum(-1)).sum(-1)
                  + ROOT_ANCHOR * aw[..., 0] * (r6 - r60).square().sum(-1))                   # (B, T)
        total = (reprojection(markers, kp, cam, sigma_px).sum() / norm + cfg.w_vel * vel + cfg.w_acc * acc
                 + cfg.w_scale * torch.log(scales[:, 1:]).square().sum(-1).mean()
                 + cfg.w_floor * floor_penalty(pos, ground, clearance, cfg.floor_tau) + anchor.mean())
        return total if targets is None else total + targets.scale * joint_target_penalty(pos, targets)

    _adam(params, cfg.lr[1], cfg.iterations[1], loss)
    with torch.no_grad():
        pos, _, _, scales = body()
        return Motion(pos[..., 0, :], reaimed_rotations(pos, glob0, scales), start.contacts, scales, start.fps)

