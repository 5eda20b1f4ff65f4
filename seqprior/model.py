"""The denoiser: a DiT-style transformer over a motion window.

Tokens are patches of ``patch`` consecutive frames. Per frame the input is the noisy motion
features, the 2D condition (gravity-view rays of the 25 canonical keypoints with their visibility,
as a normalised 2D pose plus its position and size, see ``ray_features``) and the known-3D condition (known feature values times their mask, plus the
mask). Diffusion time enters through adaLN-Zero modulation in every block. Output: the clean window.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import torch
from einops import rearrange
from torch import Tensor, nn

from .keypoint_formats import NUM_CANONICAL as NUM_KEYPOINTS  # canonical BODY_25 slots
from .motion import FEATURE_DIM


@dataclass(frozen=True)
class ModelConfig:
    frames: int = 64          # window length T
    patch: int = 2            # frames per token
    width: int = 192
    depth: int = 6
    heads: int = 4
    mlp_ratio: float = 4.0
    dropout: float = 0.0
    feature_dim: int = FEATURE_DIM
    keypoints: int = NUM_KEYPOINTS

    def to_dict(self) -> dict:
        return asdict(self)


def ray_features(rays: Tensor, vis: Tensor, eps: float = 1e-3) -> Tensor:
    """The 2D condition as a normalised 2D pose plus where and how big it is, per frame.

    Rays are mapped to the gravity-view image plane (x/z, y/z); per frame the visible keypoints are
    centred on their confidence-weighted centroid and divided by their RMS spread, so the pose does not
    depend on where the person stands; centroid and log spread (which carries the depth) come as extra
    inputs. rays (B, T, K, 3), vis (B, T, K) -> (B, T, 3K + 4). Frames with nothing visible give zeros.
    """
    w = vis.clamp(0, 1)
    ab = rays[..., :2] / rays[..., 2:].clamp(min=eps)                               # (B, T, K, 2)
    n = w.sum(-1, keepdim=True)                                                     # (B, T, 1)
    has = (n > 0).to(rays.dtype)
    c = (w[..., None] * ab).sum(-2) / n.clamp(min=eps)                              # (B, T, 2)
    d2 = (w * (ab - c[..., None, :]).square().sum(-1)).sum(-1, keepdim=True) / n.clamp(min=eps)
    spread = d2.clamp(min=eps ** 2).sqrt()                                          # (B, T, 1)
    pose = (ab - c[..., None, :]) / spread[..., None] * (w > 0)[..., None]          # (B, T, K, 2)
    frame = torch.cat([c, spread.log(), has], -1) * has                             # (B, T, 4)
    return torch.cat([pose.flatten(-2), w, frame], -1)


@torch.no_grad()
def ray_feature_stats(rays: Tensor, vis: Tensor, min_std: float = 0.05) -> tuple[Tensor, Tensor]:
    """Mean and std (floored at ``min_std``) of ``ray_features`` over training data, for normalising the
    2D condition. rays (N, T, K, 3), vis (N, T, K) -> (3K + 4,), (3K + 4,)."""
    f = ray_features(rays, vis).flatten(0, -2).double()
    return f.mean(0), f.std(0).clamp(min=min_std)


def timestep_embedding(t: Tensor, dim: int, max_period: float = 10000.0) -> Tensor:
    """Sinusoidal embedding of diffusion time t in [0, 1]. (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    args = (t.float() * 1000.0)[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def modulate(x: Tensor, shift: Tensor, scale: Tensor) -> Tensor:
    """x (B, N, C), shift/scale (B, C)."""
    return x * (1 + scale[:, None]) + shift[:, None]


class Block(nn.Module):
    """Pre-norm transformer block with adaLN-Zero conditioning (DiT)."""

    def __init__(self, width: int, heads: int, mlp_ratio: float, dropout: float):
        super().__init__()
        self.norm1 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        self.attn = nn.MultiheadAttention(width, heads, dropout=dropout, batch_first=True)
        self.norm2 = nn.LayerNorm(width, elementwise_affine=False, eps=1e-6)
        hidden = int(width * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(width, hidden), nn.GELU(approximate="tanh"), nn.Linear(hidden, width))
        self.ada = nn.Sequential(nn.SiLU(), nn.Linear(width, 6 * width))

    def forward(self, x: Tensor, c: Tensor) -> Tensor:
        """x (B, N, C), c (B, C) -> (B, N, C)."""
        s1, g1, a1, s2, g2, a2 = self.ada(c).chunk(6, dim=-1)
        h = modulate(self.norm1(x), s1, g1)
        x = x + a1[:, None] * self.attn(h, h, h, need_weights=False)[0]
        return x + a2[:, None] * self.mlp(modulate(self.norm2(x), s2, g2))


class Denoiser(nn.Module):
    """Predicts the clean (normalised) window from a noisy one and the conditions."""

    def __init__(self, cfg: ModelConfig):
        super().__init__()
        if cfg.frames % cfg.patch:
            raise ValueError(f"frames {cfg.frames} must be a multiple of patch {cfg.patch}")
        self.cfg = cfg
        D, K, P, C = cfg.feature_dim, cfg.keypoints, cfg.patch, cfg.width
        per_frame = D + K * 3 + 4 + 2 * D      # noisy x | normalised 2D pose, vis, frame | known*mask, mask
        self.embed = nn.Linear(per_frame * P, C)
        # normalisation of the 2D condition features, set from training data (saved with the weights)
        self.register_buffer("cond_mean", torch.zeros(K * 3 + 4))
        self.register_buffer("cond_std", torch.ones(K * 3 + 4))
        self.pos = nn.Parameter(torch.zeros(1, cfg.frames // P, C))
        self.t_embed = nn.Sequential(nn.Linear(C, C), nn.SiLU(), nn.Linear(C, C))
        self.blocks = nn.ModuleList(Block(C, cfg.heads, cfg.mlp_ratio, cfg.dropout) for _ in range(cfg.depth))
        self.norm_out = nn.LayerNorm(C, elementwise_affine=False, eps=1e-6)
        self.ada_out = nn.Sequential(nn.SiLU(), nn.Linear(C, 2 * C))
        self.out = nn.Linear(C, D * P)
        self.initialize_weights()

    def initialize_weights(self) -> None:
        """Xavier linears, sinusoidal positions, zeroed adaLN gates and output (DiT)."""
        for m in self.modules():
            if isinstance(m, nn.Linear):
                nn.init.xavier_uniform_(m.weight)
                nn.init.zeros_(m.bias)
        N, C = self.pos.shape[1:]
        with torch.no_grad():
            self.pos.copy_(timestep_embedding(torch.arange(N) / 1000.0, C)[None])
        for blk in self.blocks:
            nn.init.zeros_(blk.ada[-1].weight)
            nn.init.zeros_(blk.ada[-1].bias)
        nn.init.normal_(self.t_embed[0].weight, std=0.02)
        nn.init.normal_(self.t_embed[2].weight, std=0.02)
        for m in (self.ada_out[-1], self.out):
            nn.init.zeros_(m.weight)
            nn.init.zeros_(m.bias)

    @torch.no_grad()
    def set_condition_stats(self, rays: Tensor, vis: Tensor, min_std: float = 0.05) -> None:
        """Normalise the 2D condition like the data: rays (N, T, K, 3), vis (N, T, K) from training."""
        mean, std = ray_feature_stats(rays, vis, min_std)
        self.cond_mean.copy_(mean)
        self.cond_std.copy_(std)

    def forward(self, x: Tensor, t: Tensor, rays: Tensor, vis: Tensor, known: Tensor, known_mask: Tensor) -> Tensor:
        """x (B, T, D) noisy normalised features, t (B,) in [0, 1], rays (B, T, K, 3), vis (B, T, K),
        known (B, T, D) normalised known values, known_mask (B, T, D) -> x0 estimate (B, T, D)."""
        B, T, D = x.shape
        P = self.cfg.patch
        cond = (ray_features(rays, vis) - self.cond_mean) / self.cond_std                # (B, T, 3K + 4)
        h = torch.cat([x, cond, known * known_mask, known_mask], dim=-1)                # (B, T, F)
        h = self.embed(rearrange(h, "b (n p) f -> b n (p f)", p=P)) + self.pos[:, : T // P]  # (B, N, C)
        c = self.t_embed(timestep_embedding(t, self.cfg.width))                         # (B, C)
        for blk in self.blocks:
            h = blk(h, c)
        s, g = self.ada_out(c).chunk(2, dim=-1)
        out = self.out(modulate(self.norm_out(h), s, g))                                # (B, N, P*D)
        return rearrange(out, "b n (p d) -> b (n p) d", p=P)
