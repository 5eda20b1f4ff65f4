"""Known-value masks for 3D inpainting (keyframes, pinned joints, trajectories), in feature space."""
from __future__ import annotations

import torch
from torch import Tensor

from .motion import FEATURE_DIM, ROOT_POS, ROOT_ROT, feature_joint_mask
from .skeleton import JOINT_NAMES, LIMB_CHAINS, NUM_JOINTS


def known_to_joint_mask(known: Tensor, frames: int) -> Tensor:
    """The API's ``known`` mask -> per joint. (T,) frames or (T, 22) joints, True = keep -> (T, 22) bool."""
    if known.shape == (frames,):
        return known[:, None].expand(frames, NUM_JOINTS).clone()
    if known.shape == (frames, NUM_JOINTS):
        return known.clone()
    raise ValueError(f"known mask must be ({frames},) or ({frames}, {NUM_JOINTS}), got {tuple(known.shape)}")


def limb_span_mask(T: int, generator: torch.Generator) -> Tensor:
    """Everything known but one limb's rotations (a leg, an arm, both legs or both arms;
    ``skeleton.LIMB_CHAINS``) over one span of T/8 to T/2 frames: motion completion where a limb went
    unseen. -> (T, D) bool."""
    names = sorted(LIMB_CHAINS)
    limb = names[int(torch.randint(0, len(names), (1,), generator=generator))]
    n = int(torch.randint(max(1, T // 8), max(2, T // 2 + 1), (1,), generator=generator))
    start = int(torch.randint(0, T - n + 1, (1,), generator=generator))
    joints = torch.ones(T, NUM_JOINTS, dtype=torch.bool)
    joints[start:start + n, [JOINT_NAMES.index(j) for j in LIMB_CHAINS[limb]]] = False
    return feature_joint_mask(joints)


def sample_known_masks(B: int, T: int, p_known: float, generator: torch.Generator) -> Tensor:
    """Random training masks (B, T, D) bool: with probability ``p_known`` one of keyframes (a few whole
    frames), a prefix or suffix, pinned joints over all frames, the root trajectory, or everything but a
    limb over a span (``limb_span_mask``); else nothing."""
    mask = torch.zeros(B, T, FEATURE_DIM, dtype=torch.bool)
    u = torch.rand(B, generator=generator)
    kind = torch.randint(0, 5, (B,), generator=generator)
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
        elif k == 3:  # root trajectory and heading
            mask[b, :, ROOT_POS] = True
            mask[b, :, ROOT_ROT] = torch.rand(1, generator=generator) < 0.5
        else:         # a limb unseen for a span
            mask[b] = limb_span_mask(T, generator)
    return mask
