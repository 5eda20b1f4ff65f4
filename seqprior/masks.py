"""Known-value masks for 3D inpainting (keyframes, pinned joints, trajectories), in feature space."""
from __future__ import annotations

import torch
from torch import Tensor

from .motion import FEATURE_DIM, ROOT_POS, ROOT_ROT, feature_joint_mask
from .skeleton import NUM_JOINTS


def known_to_joint_mask(known: Tensor, frames: int) -> Tensor:
    """The API's ``known`` mask -> per joint. (T,) frames or (T, 22) joints, True = keep -> (T, 22) bool."""
    if known.shape == (frames,):
        return known[:, None].expand(frames, NUM_JOINTS).clone()
    if known.shape == (frames, NUM_JOINTS):
        return known.clone()
    raise ValueError(f"known mask must be ({frames},) or ({frames}, {NUM_JOINTS}), got {tuple(known.shape)}")


def sample_known_masks(B: int, T: int, p_known: float, generator: torch.Generator) -> Tensor:
    """Random training masks (B, T, D) bool: with probability ``p_known`` one of keyframes (a few whole
    frames), a prefix or suffix, pinned joints over all frames, or the root trajectory; else nothing."""
    mask = torch.zeros(B, T, FEATURE_DIM, dtype=torch.bool)
    u = torch.rand(B, generator=generator)
    kind = torch.randint(0, 4, (B,), generator=generator)
    for b in torch.nonzero(u < p_known).flatten().tolist():
        k = int(kind[b])
        if k == 0:    # keyframes
            n = int(torch.randint(1, max(2, T // 8), (1,), generator=generator))
            frames = torch.randperm(T, generator=generator)[:n]
            mask[b, frames] = True
        elif k == 1:  # prefix or suffix (motion completion)
            n = int(torch.randint(1, T // 2, (1,), generator=generator))
            sl = slice(0, n) if torch.rand(1, generator=generator) < 0.5 else slice(T - n, T)
            mask[b, sl] = True
        elif k == 2:  # pinned joints over the whole window
            joints = torch.rand(NUM_JOINTS, generator=generator) < 0.25
            mask[b] = feature_joint_mask(joints)[None].expand(T, -1)
        else:         # root trajectory and heading
            mask[b, :, ROOT_POS] = True
            mask[b, :, ROOT_ROT] = torch.rand(1, generator=generator) < 0.5
    return mask
