"""Known-value masks for training the prior's inpainting."""
import torch

from seqprior.masks import limb_span_mask, sample_known_masks
from seqprior.motion import CONTACTS, LOCAL_ROT, ROOT_POS, ROOT_ROT
from seqprior.skeleton import JOINT_NAMES, LIMB_CHAINS


def test_limb_span_mask_leaves_one_limb_unknown_over_one_span():
    g = torch.Generator().manual_seed(0)
    chains = {frozenset(JOINT_NAMES.index(j) for j in c) for c in LIMB_CHAINS.values()}
    for _ in range(50):
        m = limb_span_mask(64, g)                                          # (T, D)
        frames = (~m).any(-1).nonzero()[:, 0]
        n = len(frames)
        assert 8 <= n <= 32 and int(frames[-1] - frames[0]) == n - 1     # one span of T/8 to T/2 frames
        assert m[:, ROOT_POS].all() and m[:, ROOT_ROT].all()             # the root stays known
        rot = m[:, LOCAL_ROT].reshape(64, -1, 6)                          # joints 1..21
        unknown = {j + 1 for j in (~rot).any(-1).any(0).nonzero()[:, 0].tolist()}
        assert frozenset(unknown) in chains
        legs = any("foot" in JOINT_NAMES[j] for j in unknown)
        assert bool((~m[:, CONTACTS]).any()) == legs                      # contacts go with the feet


def test_training_masks_include_limb_spans():
    """The other kinds know at most half of a window (a prefix, a few keyframes, a quarter of the joints,
    the root); only a limb unseen for a span leaves most of it known."""
    g = torch.Generator().manual_seed(1)
    m = sample_known_masks(200, 64, 1.0, g)
    known = m.float().mean((1, 2))                                          # (B,)
    assert ((known > 0.8) & (known < 1.0)).any()
    assert (known < 0.5).any()
    assert sample_known_masks(10, 64, 0.0, g).sum() == 0
