"""Overlapping windows over long clips: split into a batch, blend back with smooth weights."""
from __future__ import annotations

import torch
from torch import Tensor


def window_starts(frames: int, window: int, stride: int) -> list[int]:
    """Start frames of windows covering ``frames``; the last window ends at the clip's end.
    A clip shorter than one window gets one (padded) window."""
    if frames <= window:
        return [0]
    starts = list(range(0, frames - window + 1, stride))
    if starts[-1] + window < frames:
        starts.append(frames - window)
    return starts


def split_windows(x: Tensor, starts: list[int], window: int) -> Tensor:
    """x (B, T, ...) -> (B * N, W, ...), windows of each sequence contiguous; zero-padded past the end."""
    B, T = x.shape[:2]
    if T < window:
        x = torch.cat([x, x.new_zeros(B, window - T, *x.shape[2:])], dim=1)
    return torch.stack([x[:, s:s + window] for s in starts], dim=1).flatten(0, 1)


def blend_weights(window: int, starts: list[int], frames: int) -> Tensor:
    """Per-window frame weights (N, W): ramps over the overlaps, so overlapping windows cross-fade."""
    N = len(starts)
    w = torch.ones(N, window)
    for i in range(N - 1):
        ov = starts[i] + window - starts[i + 1]
        if ov > 0:
            ramp = torch.linspace(0, 1, ov + 2)[1:-1]
            w[i, window - ov:] = torch.minimum(w[i, window - ov:], 1 - ramp)
            w[i + 1, :ov] = torch.minimum(w[i + 1, :ov], ramp)
    return w


def blend_windows(y: Tensor, starts: list[int], frames: int, window: int) -> Tensor:
    """Inverse of ``split_windows``: y (B * N, W, D) -> (B, T, D), weighted average over overlaps."""
    N = len(starts)
    y = y.unflatten(0, (-1, N))                                    # (B, N, W, D)
    B, _, W, D = y.shape
    w = blend_weights(window, starts, frames).to(y)                # (N, W)
    total = max(frames, window)
    acc, norm = y.new_zeros(B, total, D), y.new_zeros(total)
    for i, s in enumerate(starts):
        acc[:, s:s + W] += y[:, i] * w[i, :, None]
        norm[s:s + W] += w[i]
    return (acc / norm[None, :, None].clamp(min=1e-8))[:, :frames]
