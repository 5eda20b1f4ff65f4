"""Composing actions into windows and turning control tracks into a physically consistent Motion.

Pipeline per batch (all vectorised over the batch): sample one or two actions per window, fill their
control tracks over the window plus a pre-roll on both sides (so every window starts mid-motion),
blend them with a minimum-jerk weight over 0.3-0.6 s, integrate the stepping path and the gait phase,
plan the footsteps (``feet.py``), set the pelvis height so that every foot target is within reach
(legs never over-stretch, planted feet are exactly on the ground), solve the legs by analytic IK, pose
spine, head and arms from their angle tracks, and crop the window.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..motion import Motion
from .actions import ACTIONS, TOP_SPEED, TRACKS, Ctx, mj
from .body import synthesize

DEFAULT_ACTIONS = tuple((name, 1.0) for name in ACTIONS) + (("walk", 1.0), ("idle", 0.5), ("run", 0.5))


class SyntheticError(ValueError):
    pass


@dataclass(frozen=True)
class SyntheticConfig:
    fps: float = 30.0
    frames: int = 64
    actions: tuple[tuple[str, float], ...] = DEFAULT_ACTIONS   # (name, sampling weight); repeats add up
    transition_prob: float = 0.6          # a window holds two actions blended into each other
    blend_range: tuple[float, float] = (0.3, 0.6)        # s
    max_accel: float = 2.5                # m/s^2: speed changes between two actions blend over longer
    height_range: tuple[float, float] = (1.5, 1.95)      # m
    scale_jitter: float = 0.1             # torso / arms / legs scales in 1 +- jitter
    speed_jitter: float = 0.15            # per-person gait speed multiplier in 1 +- jitter
    position_range: float = 1.0           # the window's mean pelvis position is within +- this (x, z)
    preroll: float = 1.2                  # s simulated before the window (it starts mid-motion)
    postroll: float = 0.5                 # s simulated after it (footsteps look ahead)

    def weights(self) -> tuple[list[str], Tensor]:
        names: list[str] = []
        w: list[float] = []
        for name, weight in self.actions:
            if name not in ACTIONS:
                raise SyntheticError(f"synthetic: unknown action {name!r} (known: {', '.join(ACTIONS)})")
            if name in names:
                w[names.index(name)] += weight
            else:
                names.append(name)
                w.append(weight)
        if self.frames < 2 or self.fps <= 0 or sum(w) <= 0:
            raise SyntheticError(f"synthetic: bad config frames={self.frames} fps={self.fps} weights={w}")
        return names, torch.tensor(w, dtype=torch.float32)


def _uniform(n: int, lo: float, hi: float, g: torch.Generator, *shape: int) -> Tensor:
    return lo + (hi - lo) * torch.rand(n, *shape, generator=g)


def sample_scales(n: int, cfg: SyntheticConfig, g: torch.Generator) -> Tensor:
    """(n, 4) bone scales: overall = height / 1.69 (the rest skeleton's height), groups 1 +- jitter."""
    overall = _uniform(n, *cfg.height_range, g, 1) / 1.69
    return torch.cat([overall, _uniform(n, 1 - cfg.scale_jitter, 1 + cfg.scale_jitter, g, 3)], 1)


def _style(n: int, cfg: SyntheticConfig, scales: Tensor, g: torch.Generator) -> dict[str, Tensor]:
    """Per-person manner, shared by both actions of a window. Each (n, 1). Longer legs go faster
    (Froude scaling: speed ~ sqrt(leg length))."""
    return {"width": _uniform(n, 0.075, 0.11, g, 1), "toe_out": _uniform(n, 0.0, 0.25, g, 1),
            "lean": _uniform(n, -0.03, 0.08, g, 1), "abd": _uniform(n, 0.08, 0.25, g, 1),
            "elbow": _uniform(n, 0.1, 0.35, g, 1),
            "speed": _uniform(n, 1 - cfg.speed_jitter, 1 + cfg.speed_jitter, g, 1)
            * (scales[:, :1] * scales[:, 3:]).sqrt()}


def sample_controls(n: int, cfg: SyntheticConfig, scales: Tensor, g: torch.Generator
                    ) -> tuple[dict[str, Tensor], list[str], Tensor]:
    """Blended control tracks (n, T_ext, ...) over the pre-rolled window for people of bone scales
    (n, 4), labels, and the time axis (T_ext,) s."""
    names, w = cfg.weights()
    pad = round(cfg.preroll * cfg.fps)
    t = (torch.arange(cfg.frames + pad + round(cfg.postroll * cfg.fps), dtype=torch.float32) - pad) / cfg.fps
    dur = cfg.frames / cfg.fps
    first = torch.multinomial(w, n, replacement=True, generator=g)
    second = torch.multinomial(w, n, replacement=True, generator=g)
    two = torch.rand(n, generator=g) < cfg.transition_prob
    blend = _uniform(n, *cfg.blend_range, g, 1)
    top = torch.tensor([TOP_SPEED.get(name, 0.0) for name in names])
    slow = (top[first] + top[second])[:, None] / cfg.max_accel     # speed (and direction) changes take time
    blend = torch.maximum(blend, slow).clamp(max=0.6 * dur)
    t_c = blend / 2 + 0.1 * dur + _uniform(n, 0.0, 1.0, g, 1) * (0.7 * dur - blend).clamp(min=0)
    style = _style(n, cfg, scales, g)
    zero, end = torch.zeros(n, 1), torch.full((n, 1), dur)
    spans = ((zero, torch.where(two[:, None], t_c - blend / 2, end), two[:, None]),
             (t_c + blend / 2, end, torch.zeros(n, 1, dtype=torch.bool)))
    tracks = []
    for slot, (s0, s1, ends) in enumerate(spans):
        which = first if slot == 0 else second
        out = {k: torch.zeros(n, t.shape[0], *shape) for k, shape in TRACKS.items()}
        for a, name in enumerate(names):
            idx = torch.nonzero((which == a) & (two | (slot == 0))).flatten()
            if len(idx) == 0:
                continue
            ctx = Ctx(t, s0[idx], s1[idx], ends[idx], torch.full((len(idx), 1), slot == 0),
                      {k: v[idx] for k, v in style.items()}, g)
            for k, v in ACTIONS[name](ctx).items():
                out[k][idx] = v
        tracks.append(out)
    wgt = mj((t - (t_c - blend / 2)) / blend) * two[:, None]                       # (n, T_ext)
    c = {k: torch.lerp(tracks[0][k], tracks[1][k], wgt.view(n, -1, *[1] * len(s)))
         for k, s in TRACKS.items()}
    labels = [f"{names[a]}->{names[b]}" if tw else names[a]
              for a, b, tw in zip(first.tolist(), second.tolist(), two.tolist())]
    return c, labels, t


def generate(n: int, cfg: SyntheticConfig, generator: torch.Generator) -> tuple[Motion, list[str]]:
    """n procedural windows of cfg.frames frames at cfg.fps in a ground frame (ground y = 0, random
    heading, mean pelvis position within cfg.position_range of the origin), with foot contacts and
    per-motion bone scales, and one label per window ("walk" or "walk->sit"). Same generator state,
    same output."""
    scales = sample_scales(n, cfg, generator)
    c, labels, t = sample_controls(n, cfg, scales, generator)
    pad = round(cfg.preroll * cfg.fps)
    root, rot, contacts = synthesize(c, scales, cfg.fps, generator, slice(pad, pad + cfg.frames))
    shift = _uniform(n, -cfg.position_range, cfg.position_range, generator, 2) - root[..., [0, 2]].mean(1)
    root = root + torch.stack([shift[:, 0], torch.zeros(n), shift[:, 1]], -1)[:, None]
    return Motion(root.contiguous(), rot.contiguous(), contacts.float(), scales, cfg.fps), labels
