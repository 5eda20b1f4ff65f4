"""The lifter: a deterministic temporal network from the 2D condition to root-relative 3D joints.

It reads the same per-frame 2D condition as the denoiser (``model.ray_features``: the normalised
2D pose, visibility, position and size) through dilated temporal convolutions and regresses the
root-relative joint positions (gravity-view frame) of every frame. Regression gives the mean of
what the 2D allows, which is what reconstruction accuracy asks for where the 2D is seen; the
diffusion prior supplies what the 2D does not pin (hidden spans, missing frames, rotations).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import Tensor, nn

from .keypoint_formats import CANONICAL, NUM_CANONICAL, mirror_canonical
from .model import ray_feature_stats, ray_features
from .skeleton import NUM_JOINTS, SKELETON


@dataclass(frozen=True)
class LifterConfig:
    width: int = 256
    dilations: tuple[int, ...] = (1, 2, 4, 8, 16, 1)   # receptive field 1 + 2 * sum = 65 frames
    kernel: int = 3
    dropout: float = 0.1
    keypoints: int = NUM_CANONICAL

    def to_dict(self) -> dict:
        return asdict(self)


class TemporalBlock(nn.Module):
    """Pre-norm residual block: dilated temporal convolution, GELU, pointwise convolution."""

    def __init__(self, width: int, kernel: int, dilation: int, dropout: float):
        super().__init__()
        self.norm = nn.LayerNorm(width)
        self.conv = nn.Conv1d(width, width, kernel, dilation=dilation, padding=dilation * (kernel // 2),
                              padding_mode="replicate")
        self.point = nn.Conv1d(width, width, 1)
        self.drop = nn.Dropout(dropout)

    def forward(self, h: Tensor) -> Tensor:
        """h (B, T, C) -> (B, T, C)."""
        y = self.norm(h).transpose(1, 2)                                   # (B, C, T)
        y = self.point(nn.functional.gelu(self.conv(y)))
        return h + self.drop(y.transpose(1, 2))


class Lifter(nn.Module):
    """rays (B, T, K, 3), vis (B, T, K) -> root-relative joints (B, T, J, 3), metres."""

    def __init__(self, cfg: LifterConfig):
        super().__init__()
        self.cfg = cfg
        F = cfg.keypoints * 3 + 4
        self.register_buffer("cond_mean", torch.zeros(F))
        self.register_buffer("cond_std", torch.ones(F))
        self.embed = nn.Linear(F, cfg.width)
        self.blocks = nn.ModuleList(TemporalBlock(cfg.width, cfg.kernel, d, cfg.dropout) for d in cfg.dilations)
        self.norm_out = nn.LayerNorm(cfg.width)
        self.out = nn.Linear(cfg.width, NUM_JOINTS * 3)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier linears and convolutions, zero biases; zero output so training starts at the root."""
        for m in self.modules():
            if isinstance(m, (nn.Linear, nn.Conv1d)):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        nn.init.zeros_(self.out.weight)

    @torch.no_grad()
    def set_condition_stats(self, rays: Tensor, vis: Tensor, min_std: float = 0.05) -> None:
        """Normalise the 2D condition like the data: rays (N, T, K, 3), vis (N, T, K)."""
        mean, std = ray_feature_stats(rays, vis, min_std)
        self.cond_mean.copy_(mean)
        self.cond_std.copy_(std)

    def forward(self, rays: Tensor, vis: Tensor) -> Tensor:
        B, T, K, _ = rays.shape
        h = self.embed((ray_features(rays, vis) - self.cond_mean) / self.cond_std)   # (B, T, C)
        for blk in self.blocks:
            h = blk(h)
        out = self.out(self.norm_out(h)).unflatten(-1, (NUM_JOINTS, 3))              # (B, T, J, 3)
        return out - out[..., :1, :]                                                  # root at the origin


def lift_mirrored(lifter: Lifter, rays: Tensor, vis: Tensor) -> Tensor:
    """Test-time mirror averaging: the lifter on the 2D and on its mirror image (gravity-view x -> -x,
    left <-> right keypoints; training mirrors motions the same way), the second answer mirrored back,
    the two averaged. rays (B, T, K, 3), vis (B, T, K) -> (B, T, J, 3)."""
    a = lifter(rays, vis)
    b = lifter(mirror_canonical(rays), vis[..., list(CANONICAL.flip)])
    return 0.5 * (a + b[..., list(SKELETON.mirror), :] * rays.new_tensor([-1.0, 1.0, 1.0]))


def lifter_loss(pred: Tensor, target: Tensor, weight: Tensor | None = None) -> Tensor:
    """Mean per-joint L2 distance (metres) between root-relative joints (B, T, J, 3): the MPJPE itself,
    which is less swayed by the few hopeless windows than a squared loss. ``weight`` (B, T, J): a
    weighted mean instead."""
    err = (pred - target).norm(dim=-1)                                             # (B, T, J)
    return err.mean() if weight is None else (weight * err).sum() / weight.sum().clamp(min=1e-6)


def load_lifter(entry: dict, where) -> Lifter:
    """A lifter from its checkpoint entry ``{"config": dict, "weights": state dict}``."""
    from .checkpoint import load_component
    return load_component(entry, Lifter, LifterConfig, where, "lifter")
