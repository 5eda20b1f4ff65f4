"""Diffusion maths: schedule, forward noising, a deterministic DDIM sampler and small wrappers.

Nothing here knows about skeletons. A *denoiser* is any callable ``denoiser(x, t, **cond) -> x0``
with x (B, T, D) noisy data, t (B,) diffusion time in [0, 1] (1 = pure noise) and x0 the clean
estimate. Samplers are pure functions of (denoiser, x, schedule, *, cond, generator); guidance and
inpainting are wrappers that return new denoisers.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable

import torch
from torch import Tensor

Denoiser = Callable[..., Tensor]


@dataclass(frozen=True)
class DiffusionConfig:
    schedule_shift: float = 0.008   # cosine schedule offset s (Nichol & Dhariwal)
    t_min: float = 1e-3
    sample_steps: int = 20          # default number of sampling steps
    rho: float = 1.0                # time spacing exponent for the sampler (1 = uniform in t)

    def to_dict(self) -> dict:
        return asdict(self)


def alpha_bar(t: Tensor, s: float = 0.008) -> Tensor:
    """Cosine schedule: signal fraction at time t. (...,) -> (...,), alpha_bar(0) ~ 1, alpha_bar(1) ~ 0."""
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    return (f / math.cos(s / (1 + s) * math.pi / 2) ** 2).clamp(1e-5, 1.0 - 1e-6)


def q_sample(x0: Tensor, t: Tensor, noise: Tensor, s: float = 0.008) -> Tensor:
    """Noise clean data to time t. x0, noise (B, ...), t (B,) -> (B, ...)."""
    a = alpha_bar(t, s).reshape(-1, *([1] * (x0.dim() - 1)))
    return a.sqrt() * x0 + (1 - a).sqrt() * noise


def training_times(n: int, power: float, generator: torch.Generator) -> Tensor:
    """Diffusion times for training, (n,) in [0, 1]: t = 1 - (1 - u)^power with u uniform, so power > 1
    puts more of the training at high noise (power 1 = uniform)."""
    return 1 - (1 - torch.rand(n, generator=generator)) ** power


def as_generator(seed: int | torch.Generator) -> torch.Generator:
    """A seed (int) -> a new CPU generator seeded with it; a generator is used as it is (its state moves on)."""
    if isinstance(seed, torch.Generator):
        return seed
    if isinstance(seed, bool) or not isinstance(seed, int):
        raise ValueError(f"seed must be an int or a torch.Generator, got {type(seed).__name__}")
    if not -2**63 <= seed < 2**64:                                      # what torch's generator takes
        raise ValueError(f"seed must be between -2**63 and 2**64 - 1, got {seed}")
    return torch.Generator().manual_seed(seed)


def sample_times(steps: int, cfg: DiffusionConfig = DiffusionConfig()) -> Tensor:
    """Decreasing times (steps + 1,) from 1 to 0 for a sampler with ``steps`` denoiser calls."""
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    u = torch.linspace(1.0, 0.0, steps + 1)
    return u ** cfg.rho


def ddim_sample(denoiser: Denoiser, x: Tensor, times: Tensor, *, cond: dict | None = None,
                generator: torch.Generator | None = None, eta: float = 0.0,
                cfg: DiffusionConfig = DiffusionConfig()) -> Tensor:
    """DDIM with x0 prediction. x (B, T, D) starting noise at times[0]; times (N+1,) decreasing to 0.
    eta = 0 is deterministic; eta > 0 adds fresh noise drawn from ``generator``. Returns x0 (B, T, D)."""
    cond = cond or {}
    B = x.shape[0]
    x0 = x
    for i in range(len(times) - 1):
        t, t_next = times[i], times[i + 1]
        x0 = denoiser(x, t.expand(B).to(x), **cond)
        if t_next <= 0:
            break
        a, a_next = alpha_bar(t, cfg.schedule_shift), alpha_bar(t_next, cfg.schedule_shift)
        eps = (x - a.sqrt() * x0) / (1 - a).sqrt()
        sigma = eta * ((1 - a_next) / (1 - a) * (1 - a / a_next)).clamp(min=0).sqrt()
        x = a_next.sqrt() * x0 + (1 - a_next - sigma ** 2).clamp(min=0).sqrt() * eps
        if eta > 0:
            x = x + sigma * torch.randn(x.shape, generator=generator, dtype=x.dtype, device=x.device)
    return x0


def with_inpainting(denoiser: Denoiser, known: Tensor, mask: Tensor) -> Denoiser:
    """Replacement inpainting on the x0 estimate: known (B, T, D) values where mask (B, T, D) is True."""
    def wrapped(x, t, **cond):
        return torch.where(mask, known, denoiser(x, t, **cond))
    return wrapped


def with_cfg(denoiser: Denoiser, scale: float, uncond: dict) -> Denoiser:
    """Classifier-free guidance: x0_u + scale * (x0_c - x0_u); ``uncond`` overrides condition entries
    for the unconditional pass. scale = 1 is the plain conditional model."""
    if scale == 1.0:
        return denoiser

    def wrapped(x, t, **cond):
        c = denoiser(x, t, **cond)
        u = denoiser(x, t, **{**cond, **uncond})
        return u + scale * (c - u)
    return wrapped


def with_x0_guidance(denoiser: Denoiser, loss_fn: Callable[[Tensor], Tensor], scale: float,
                     iters: int = 1, t_max: float = 1.0) -> Denoiser:
    """Reconstruction guidance: a few gradient steps on the x0 estimate, x0 <- x0 - scale * dL/dx0,
    with loss_fn(x0 (B, T, D)) -> scalar (e.g. a reprojection error). Applied for t <= t_max only.
    The gradient is taken with respect to x0, not through the network, so it costs no backward pass."""
    def wrapped(x, t, **cond):
        x0 = denoiser(x, t, **cond)
        if scale <= 0 or float(t.max()) > t_max:
            return x0
        for _ in range(iters):
            with torch.enable_grad():
                x0 = x0.detach().requires_grad_(True)
                g, = torch.autograd.grad(loss_fn(x0), x0)
            x0 = (x0 - scale * g).detach()
        return x0
    return wrapped
