import torch

from seqprior.unseen_spans import blinded, border_corrected, grow_in_time, run_lengths


def test_run_lengths_counts_each_run_along_the_last_axis():
    mask = torch.tensor([[1, 1, 0, 1, 1, 1, 0, 0, 1], [0, 0, 0, 0, 0, 0, 0, 0, 0]], dtype=torch.bool)
    expected = torch.tensor([[2, 2, 0, 3, 3, 3, 0, 0, 1], [0] * 9])
    assert torch.equal(run_lengths(mask), expected)
    assert torch.equal(run_lengths(mask[:, None]), expected[:, None])          # leading axes kept


def test_grow_in_time_widens_each_run_by_the_given_frames():
    mask = torch.zeros(1, 12, 2, dtype=torch.bool)
    mask[0, 5, 0] = True
    grown = grow_in_time(mask, 2)
    assert grown[0, :, 0].nonzero().flatten().tolist() == [3, 4, 5, 6, 7]
    assert not grown[0, :, 1].any()


def test_blinded_grows_only_long_unseen_runs():
    vis = torch.ones(1, 30, 2)
    vis[0, 10:20, 0] = 0          # a long run of keypoint 0
    vis[0, 4:6, 1] = 0            # a short one of keypoint 1
    out = blinded(vis, min_frames=8, ring=3)
    assert (out[0, 7:23, 0] == 0).all() and (out[0, :7, 0] == 1).all() and (out[0, 23:, 0] == 1).all()
    assert torch.equal(out[0, :, 1], vis[0, :, 1])


def _case(T=40, a=12, b=28, ring=3):
    """A joint unseen in [a, b); answers: truth outside, truth + bias where the joint is not seen."""
    g = torch.Generator().manual_seed(0)
    truth = torch.randn(1, T, 2, 3, generator=g, dtype=torch.float64)
    seen = torch.ones(1, T, 2, dtype=torch.bool)
    seen[0, a:b, 0] = False
    seen_blind = seen.clone()
    seen_blind[0, max(0, a - ring):b + ring, 0] = False
    bias = torch.tensor([0.1, -0.2, 0.05], dtype=torch.float64)
    joints = truth + (~seen)[..., None] * bias
    blind = truth + (~seen_blind)[..., None] * bias
    return truth, joints, blind, seen, seen_blind


def test_border_correction_removes_a_steady_error_of_the_unseen_joint():
    truth, joints, blind, seen, seen_blind = _case()
    out = border_corrected(joints, blind, seen, seen_blind, min_frames=8, ring=3)
    assert torch.allclose(out, truth, atol=1e-12)


def test_border_correction_leaves_seen_frames_and_short_runs_alone():
    truth, joints, blind, seen, seen_blind = _case(a=12, b=17)                  # a 5-frame run
    out = border_corrected(joints, blind, seen, seen_blind, min_frames=8, ring=3)
    assert torch.equal(out, joints)
    truth, joints, blind, seen, seen_blind = _case()
    out = border_corrected(joints, blind, seen, seen_blind, min_frames=8, ring=3)
    assert torch.equal(out[seen], joints[seen])


def test_border_correction_fades_towards_a_clip_end_without_a_border():
    T = 30
    truth, joints, blind, seen, seen_blind = _case(T=T, a=18, b=T)
    out = border_corrected(joints, blind, seen, seen_blind, min_frames=8, ring=3)
    left = (out - truth)[0, 18:, 0].norm(dim=-1)                                 # residual error per frame
    assert left[0] < 0.1 * (joints - truth)[0, 18, 0].norm()                     # corrected at the border
    assert (left[1:] >= left[:-1] - 1e-12).all()                                 # less and less further in
