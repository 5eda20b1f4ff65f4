"""Long spans of unseen keypoints, and a regressor's answer inside them corrected by its own error at
their borders.

The lifter answers a joint it does not see from the rest of the body and its motion. Inside a long
span that answer is off in a way that changes slowly over time (a stride's width, the legs' lengths),
and at the span's borders the error can be measured: the same network, run again with the span grown
by a few frames, answers there without seeing the joint, while its answer seeing it is much closer to
the truth. The difference, interpolated linearly across the span between its two borders, is added
inside. (Benchmark's held-out clips, 4 s, legs hidden: hidden joints 105.4 -> 95.0 mm; docs/rounds.md.)
"""
from __future__ import annotations

import torch
from torch import Tensor


def run_starts(mask: Tensor) -> Tensor:
    """True where a run of True begins along the last axis. mask (..., T) bool -> (..., T) bool."""
    return mask & ~torch.cat([torch.zeros_like(mask[..., :1]), mask[..., :-1]], -1)


def run_lengths(mask: Tensor) -> Tensor:
    """The length of the run of True each element lies in along the last axis, 0 where False.
    mask (..., T) bool -> (..., T) long."""
    if mask.numel() == 0:
        return torch.zeros(mask.shape, dtype=torch.long)
    T = mask.shape[-1]
    m = mask.reshape(-1, T)
    run_id = torch.cumsum(run_starts(m).flatten(), 0).reshape(m.shape) * m        # 0 outside runs
    counts = torch.bincount(run_id.flatten(), minlength=int(run_id.max()) + 1)
    counts[0] = 0
    return counts[run_id].reshape(mask.shape)


def grow_in_time(mask: Tensor, frames: int) -> Tensor:
    """True also within ``frames`` frames of a True. mask (P, T, K) bool -> (P, T, K) bool."""
    if frames <= 0:
        return mask
    x = mask.float().transpose(1, 2)                                              # (P, K, T)
    return (torch.nn.functional.max_pool1d(x, 2 * frames + 1, 1, frames) > 0).transpose(1, 2)


def blinded(vis: Tensor, min_frames: int, ring: int) -> Tensor:
    """Visibility with every run of at least ``min_frames`` frames in which a keypoint is unseen grown
    by ``ring`` frames on each side (the keypoint unseen there too); shorter runs stay as they are.
    vis (P, T, K) confidences -> (P, T, K)."""
    unseen = (vis <= 0).transpose(1, 2)                                           # (P, K, T)
    long = (run_lengths(unseen) >= min_frames).transpose(1, 2)
    return vis * ~grow_in_time(long, ring)


def border_corrected(joints: Tensor, blind: Tensor, seen: Tensor, seen_blind: Tensor,
                     min_frames: int, ring: int) -> Tensor:
    """``joints`` answered from the 2D as given and ``blind`` from the 2D of ``blinded(vis, min_frames,
    ring)`` (P, T, J, 3); where each joint was seen in each (P, T, J) bool. Every run of at least
    ``min_frames`` frames in which a joint is not seen gets, on each side, the mean of ``joints - blind``
    over its border frames (the ``ring`` frames next to it that are seen in the first and not in the
    second), interpolated linearly across the run (a side without border frames, at the clip's ends,
    counts as no error), added. Other frames stay. -> (P, T, J, 3)."""
    P, T, J, _ = joints.shape
    diff = joints - blind
    border = seen & ~seen_blind
    out = joints.clone()
    unseen = ~seen.transpose(1, 2)                                                # (P, J, T)
    lengths = run_lengths(unseen)
    for p, j, a in torch.nonzero(run_starts(unseen) & (lengths >= min_frames)).tolist():
        b = a + int(lengths[p, j, a])
        t = torch.arange(a, b, dtype=joints.dtype)
        w_right = ((t - a + 1) / (b - a + 1))[:, None]                            # (n, 1)
        for lo, hi, w in ((max(0, a - ring), a, 1 - w_right), (b, min(T, b + ring), w_right)):
            frames = torch.arange(lo, hi)[border[p, lo:hi, j]]
            if len(frames):
                out[p, a:b, j] += w * diff[p, frames, j].mean(0)
    return out
