from dataclasses import replace

import pytest
import torch

from seqprior import metrics
from seqprior.fit import FitConfig, fit, fit_all, pixels_per_metre
from seqprior.ground import foot_clearance
from seqprior.keypoint_formats import load_format, marker_positions
from seqprior.linearised_refinement import (chain_matrix, fit_all_linearised, linearise, model_clearance,
                                            model_points, rebuild_steps)
from seqprior.rotations import axis_angle_to_matrix, matrix_to_rot6d, rot6d_to_matrix
from seqprior.skeleton import JOINT_NAMES, PARENTS, forward_kinematics, scaled_offsets
from test_fit import CAM, LIMBS, observe, walk

J = JOINT_NAMES.index
FMT = load_format("body25")


def test_chain_matrix_holds_each_point_and_its_ancestors():
    C = chain_matrix(tuple(FMT.joints))
    assert C.shape == (22 + FMT.num_keypoints, 22) and bool((C[:, 0] == 1).all())
    chain, k = set(), J("left_wrist")
    while k >= 0:
        chain.add(k)
        k = PARENTS[k]
    assert set(torch.nonzero(C[J("left_wrist")]).flatten().tolist()) == chain
    assert torch.equal(C[22:], C[list(FMT.joints)])


def _point(B: int = 2, T: int = 4):
    """A random point of the model in float64: r6 (22, 6, N) off the rotation manifold (any 6D), root
    (3, N), scales (B, 4), anchor target (22, 6, N)."""
    g = torch.Generator().manual_seed(5)
    N = B * T
    r6 = torch.randn(22, 6, N, generator=g, dtype=torch.float64)
    root = torch.randn(3, N, generator=g, dtype=torch.float64)
    scales = torch.tensor([[1.0, 1.1, 0.9, 1.05], [0.95, 1.0, 1.2, 0.8]], dtype=torch.float64)[:B]
    return r6, root, scales, torch.randn(22, 6, N, generator=g, dtype=torch.float64)


def _exact(r6, root, scales, target):
    """Points (P, 3, N) by FK and markers, and squared anchor residuals (22, N)."""
    N = root.shape[1]
    local = rot6d_to_matrix(r6.transpose(1, 2))                                      # (22, N, 3, 3)
    per_frame = scales.repeat_interleave(N // scales.shape[0], 0)
    pos, glob = forward_kinematics(root.T, local.transpose(0, 1), scaled_offsets(per_frame))
    pts = torch.cat([pos, marker_positions(pos, glob, FMT, per_frame[:, 0])], 1).permute(1, 2, 0)
    return pts, (matrix_to_rot6d(local) - target.transpose(1, 2)).square().sum(-1)


def test_model_is_forward_kinematics_to_first_order():
    r6, root, scales, target = _point()
    lin = linearise(r6, root, scales, target, FMT)
    pts, anchor = model_points(lin, r6, root, scales)
    pts0, anchor0 = _exact(r6, root, scales, target)
    assert torch.allclose(pts, pts0, atol=1e-12) and torch.allclose(anchor, anchor0, atol=1e-12)
    g = torch.Generator().manual_seed(6)
    free = torch.cat([torch.zeros(2, 1, dtype=torch.float64), torch.randn(2, 3, generator=g, dtype=torch.float64)], 1)
    for which, step in ((0, torch.randn(r6.shape, generator=g, dtype=torch.float64)),
                        (1, torch.randn(root.shape, generator=g, dtype=torch.float64)), (2, free)):
        gaps = []
        for eps in (1e-4, 1e-5):
            at = [r6, root, scales]
            at[which] = at[which] + eps * step
            p, a = _exact(*at, target)
            pm, am = model_points(lin, *at)
            gaps.append(max((p - pm).abs().max().item(), (a - am).abs().max().item()))
        # the model's error is second order: ten times smaller a step, a hundred times smaller an error
        assert gaps[1] < 0.02 * gaps[0] + 1e-12, (which, gaps)


def test_model_clearance_is_the_feet_clearance():
    r6, root, scales, target = _point()
    lin = linearise(r6, root, scales, target, FMT)
    other = scales.clone()
    other[:, 1:] *= torch.tensor([0.9, 1.15, 1.1], dtype=torch.float64)
    for s in (scales, other):
        assert torch.allclose(model_clearance(lin, s), foot_clearance(s), atol=1e-12)


def test_rebuild_steps_grow_to_the_longest_interval():
    assert rebuild_steps(100, 16) == [0, 1, 2, 3, 4, 6, 9, 13, 19, 28, 42, 58, 74, 90]
    assert rebuild_steps(5, 1) == [0, 1, 2, 3, 4] and rebuild_steps(0, 16) == [0]


def _stage2(m, start, steps: int, relinearise: int, anchor: float = 0.01):
    kp = observe(m)
    cfg = FitConfig(iterations=(0, steps), relinearise=relinearise, w_pose=0.0, w_limits=0.0, w_rot_smooth=0.0,
                    w_upright=0.0)
    sigma = cfg.sigma_m * pixels_per_metre(kp.data, FMT, CAM)
    stage = fit_all if relinearise == 0 else fit_all_linearised
    return stage(kp.data, FMT, CAM, cfg, 30.0, start, start, anchor, None, sigma)


def _perturbed(m, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    return replace(m, rot=m.rot @ axis_angle_to_matrix(0.25 * torch.randn(m.rot.shape[:-1], generator=g)))


def test_rebuilt_at_every_step_it_is_the_exact_stage():
    m = walk(T=8)
    start = _perturbed(m)
    exact, lin = _stage2(m, start, 25, 0), _stage2(m, start, 25, 1)
    assert torch.allclose(lin.joint_positions(), exact.joint_positions(), atol=5e-5)     # float32 rounding
    assert torch.allclose(lin.scales, exact.scales, atol=1e-6)


def test_linearised_stage_explains_the_2d_and_is_deterministic():
    m = walk(T=12)
    noisy = _perturbed(m)
    err = lambda x: metrics.pa_mpjpe(x.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])  # noqa: E731
    out = _stage2(m, noisy, 80, 16)
    exact = _stage2(m, noisy, 80, 0)
    assert err(out) < 0.4 * err(noisy), (err(noisy), err(out))
    assert err(out) < 1.25 * err(exact), (err(exact), err(out))
    again = _stage2(m, noisy, 80, 16)
    assert torch.equal(again.root_pos, out.root_pos) and torch.equal(again.rot, out.rot)


@pytest.mark.parametrize("init", [True, False])
def test_fit_runs_linearised_with_and_without_an_init(init):
    m = walk(T=21)
    kp = observe(m)
    cfg = FitConfig(iterations=(30, 60), relinearise=16)
    noisy = _perturbed(m, 2)
    out = fit(kp, CAM, cfg, init=noisy if init else None, anchor_weight=0.01 if init else 0.0)
    assert out.frames == 21 and torch.isfinite(out.joint_positions()).all()
    if init:
        before = metrics.pa_mpjpe(noisy.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
        after = metrics.pa_mpjpe(out.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
        assert after < 0.6 * before, (before, after)
