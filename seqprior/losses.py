"""Geometry losses on motion features (they live with the motion code, not with the diffusion maths)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor

from .keypoint_formats import CANONICAL, marker_positions
from .motion import ROOT_POS, unpack_features
from .skeleton import SKELETON, forward_kinematics, scaled_offsets


@dataclass(frozen=True)
class LossWeights:
    features: float = 1.0      # normalised feature MSE
    root: float = 2.0          # normalised root (image position and log depth): 3 of 139 features, but
                               # nothing else pins the depth, so it gets its own weight
    joints: float = 20.0       # FK joint positions relative to the root (squared m)
    velocity: float = 200.0    # FK joint velocities (squared m / frame)
    rays: float = 200.0        # direction of each canonical marker from the camera (reprojection)
    contact: float = 200.0     # a foot in contact does not slide (squared m / frame)

    def to_dict(self) -> dict:
        return asdict(self)


def fk_features(x: Tensor, scales: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Denormalised features (B, T, D), scales (B, 4) -> joints (B, T, J, 3), global rots (B, T, J, 3, 3),
    contacts (B, T, 4)."""
    root, rot, contacts = unpack_features(x)
    pos, glob = forward_kinematics(root, rot, scaled_offsets(scales)[:, None])
    return pos, glob, contacts


def marker_directions(pos: Tensor, glob: Tensor) -> Tensor:
    """Unit directions from the camera (origin) to the canonical markers. (B, T, J, 3) -> (B, T, 25, 3)."""
    return torch.nn.functional.normalize(marker_positions(pos, glob, CANONICAL), dim=-1, eps=1e-6)


def geometry_losses(pred: Tensor, target: Tensor, scales: Tensor, frame_weight: Tensor | None = None) -> dict:
    """pred, target: denormalised features (B, T, D); scales (B, 4); frame_weight (B,) per-sample weight.
    Returns a dict of scalar losses: joints, velocity, rays, contact."""
    p_pos, p_glob, _ = fk_features(pred, scales)
    t_pos, t_glob, t_contact = fk_features(target, scales)
    w = torch.ones(pred.shape[0], device=pred.device) if frame_weight is None else frame_weight
    per = lambda v: (v.flatten(1).mean(1) * w).mean()  # noqa: E731  per-sample mean, then weighted
    rel = lambda x: x - x[:, :, :1]  # noqa: E731  root-relative: depth is ambiguous, the pose is not
    out = {"joints": per((rel(p_pos) - rel(t_pos)).square().sum(-1))}
    out["velocity"] = per(((p_pos[:, 1:] - p_pos[:, :-1]) - (t_pos[:, 1:] - t_pos[:, :-1])).square().sum(-1))
    out["rays"] = per((marker_directions(p_pos, p_glob) - marker_directions(t_pos, t_glob)).square().sum(-1))
    feet = list(SKELETON.contact_joints)
    foot_vel = (p_pos[:, 1:, feet] - p_pos[:, :-1, feet]).square().sum(-1)            # (B, T-1, 4)
    out["contact"] = per(foot_vel * t_contact[:, 1:].clamp(0, 1))
    return out


def total_loss(pred_n: Tensor, target_n: Tensor, pred: Tensor, target: Tensor, scales: Tensor,
               weights: LossWeights, frame_weight: Tensor | None = None) -> tuple[Tensor, dict]:
    """Feature MSE on normalised features (B, T, D) plus the geometry losses on the denormalised ones."""
    terms = geometry_losses(pred, target, scales, frame_weight)
    terms["features"] = (pred_n - target_n).square().mean()
    terms["root"] = (pred_n[..., ROOT_POS] - target_n[..., ROOT_POS]).square().mean()
    total = sum(getattr(weights, k) * v for k, v in terms.items())
    return total, {k: float(v.detach()) for k, v in terms.items()}

