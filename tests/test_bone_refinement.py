from dataclasses import replace

import torch

from seqprior import metrics
from seqprior.bone_refinement import (ancestor_matrix, body_directions, bone_lengths, fit_bones, place_points,
                                      point_matrix)
from seqprior.fit import FitConfig, fit, pixels_per_metre
from seqprior.keypoint_formats import load_format, marker_positions
from seqprior.motion import Motion
from seqprior.rotations import axis_angle_to_matrix
from seqprior.skeleton import JOINT_NAMES, PARENTS, scaled_offsets
from test_fit import CAM, LIMBS, observe, walk

J = JOINT_NAMES.index


def random_motion(T: int = 5, dtype=torch.float64) -> Motion:
    g = torch.Generator().manual_seed(3)
    rot = axis_angle_to_matrix(0.6 * torch.randn(1, T, 22, 3, generator=g, dtype=dtype))
    root = torch.tensor([0.1, -0.4, 4.0], dtype=dtype) + 0.1 * torch.randn(1, T, 3, generator=g, dtype=dtype)
    scales = torch.tensor([[1.05, 0.8, 1.1, 0.95]], dtype=dtype)
    return Motion(root, rot, torch.zeros(1, T, 4, dtype=dtype), scales, 30.0)


def test_ancestor_matrix_follows_the_chains():
    A = ancestor_matrix()
    assert A.shape == (22, 21) and A[0].sum() == 0
    # the left wrist hangs from pelvis - spine1 - spine2 - spine3 - collar - shoulder - elbow - wrist
    chain, k = [], J("left_wrist")
    while k > 0:
        chain.append(k - 1)
        k = PARENTS[k]
    assert sorted(torch.nonzero(A[J("left_wrist")]).flatten().tolist()) == sorted(chain) and len(chain) == 7


def test_bone_directions_place_the_joints_and_markers_of_forward_kinematics():
    m = random_motion()
    fmt = load_format("body25")
    R0, dirs, pos, glob = body_directions(m)
    assert torch.allclose(dirs.norm(dim=-1), torch.ones(()).double(), atol=1e-12)
    on = list(fmt.joints)
    off = fmt.offsets_tensor(torch.float64) * m.scales[:, :1, None]
    marker_off = (R0.transpose(-1, -2)[:, :, None] @ glob[..., on, :, :] @ off[..., None])[..., 0]
    extra = torch.cat([torch.zeros_like(pos), marker_off], -2)
    pts = place_points(m.root_pos, R0, bone_lengths(m.scales), dirs, point_matrix(on), extra)
    assert torch.allclose(pts[..., :22, :], pos, atol=1e-10)
    assert torch.allclose(pts[..., 22:, :], marker_positions(pos, glob, fmt, m.scales[:, :1].expand(-1, 5)),
                          atol=1e-10)
    assert torch.allclose(bone_lengths(m.scales), scaled_offsets(m.scales)[:, 1:].norm(dim=-1), atol=1e-12)


def _stage2(m: Motion, start: Motion, steps: int, anchor: float = 0.01) -> Motion:
    """``fit_bones`` from ``start`` against the 2D of ``m``."""
    kp = observe(m)
    fmt = load_format("body25")
    cfg = FitConfig(iterations=(0, steps), bone_directions=True)
    sigma = cfg.sigma_m * pixels_per_metre(kp.data, fmt, CAM)
    return fit_bones(kp.data, fmt, CAM, cfg, start, anchor, None, sigma)


def test_no_steps_give_back_the_start_twists_included():
    m = walk(T=6)
    out = _stage2(m, m, 0)
    assert torch.allclose(out.joint_positions(), m.joint_positions(), atol=1e-5)
    assert torch.allclose(out.rot, m.rot, atol=1e-4)                          # the twists come back unchanged


def test_steps_explain_the_2d_with_exact_bone_lengths():
    m = walk(T=12)
    g = torch.Generator().manual_seed(1)
    noisy = replace(m, rot=m.rot @ axis_angle_to_matrix(0.25 * torch.randn(m.rot.shape[:-1], generator=g)))
    err = lambda x: metrics.pa_mpjpe(x.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])  # noqa: E731
    out = _stage2(m, noisy, 80)
    assert err(out) < 0.4 * err(noisy), (err(noisy), err(out))
    pos = out.fk()[0]
    bones = (pos[..., 1:, :] - pos[..., list(PARENTS[1:]), :]).norm(dim=-1)
    assert torch.allclose(bones, scaled_offsets(out.scales)[:, None, 1:].norm(dim=-1), atol=1e-5)
    again = _stage2(m, noisy, 80)
    assert torch.equal(again.root_pos, out.root_pos) and torch.equal(again.rot, out.rot)


def test_fit_refines_on_bone_directions_when_asked():
    m = walk(T=21)
    kp = observe(m)
    g = torch.Generator().manual_seed(2)
    noisy = replace(m, rot=m.rot @ axis_angle_to_matrix(0.25 * torch.randn(m.rot.shape[:-1], generator=g)))
    cfg = FitConfig(iterations=(30, 60), bone_directions=True)
    out = fit(kp, CAM, cfg, init=noisy, anchor_weight=0.01)
    assert out.frames == 21 and torch.isfinite(out.joint_positions()).all()
    before = metrics.pa_mpjpe(noisy.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
    after = metrics.pa_mpjpe(out.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
    assert after < 0.6 * before, (before, after)
