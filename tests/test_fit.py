import math
from dataclasses import replace

import pytest
import torch

from seqprior import metrics
from seqprior.camera import Camera
from seqprior.fit import (ARM_JOINTS, FOOT_KEYPOINTS, LEG_JOINTS, FitConfig, aligned_reprojection, feet_unseen, fit,
                          fit_offset, group_chains, hinge_penalty, mirror_permutations, neutral_pose,
                          pixels_per_metre, swapped_back)
from seqprior.keypoint_formats import load_format, marker_positions
from seqprior.keypoints import Keypoints
from seqprior.motion import (Motion, correction_from_keyframes, interpolate_frames, keyframes, motion_at,
                             motion_from_keyframes)
from seqprior.rotations import axis_angle_to_matrix, axis_rotation, yaw_matrix
from seqprior.skeleton import JOINT_NAMES

J = JOINT_NAMES.index
LIMBS = [J(f"{s}_{n}") for s in ("left", "right") for n in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")]
CAM = Camera.from_image(1920, 1080, focal=2400.0, pitch=-0.1)
CFG = FitConfig(iterations=(100, 100))


def walk(T: int = 20, fps: float = 30.0, yaw: float = 2.4) -> Motion:
    """Our skeleton walking 4.5 m in front of the camera, arms down, legs and arms swinging."""
    t = torch.arange(T, dtype=torch.float32) / fps
    ph = 2 * math.pi * t
    rot = torch.eye(3).repeat(T, 22, 1, 1)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        rot[:, J(f"{side}_hip")] = axis_rotation("X", -0.4 * sign * torch.sin(ph))
        rot[:, J(f"{side}_knee")] = axis_rotation("X", 0.35 * (1 + torch.sin(ph - 1.2 + (sign < 0) * math.pi)))
        rot[:, J(f"{side}_shoulder")] = axis_rotation("Z", torch.full((T,), -1.2 * sign)) @ \
            axis_rotation("Y", 0.3 * torch.sin(ph))
        rot[:, J(f"{side}_elbow")] = axis_rotation("Y", torch.full((T,), -0.4 * sign))
    rot[:, 0] = yaw_matrix(torch.full((T,), yaw))
    fwd = torch.tensor([math.sin(yaw), 0.0, math.cos(yaw)])
    root = torch.tensor([0.2, 0.93 - 1.3, 4.5]) + t[:, None] * fwd * 1.1
    return Motion(root[None], rot[None], torch.zeros(1, T, 4), fps=fps)


def observe(m: Motion, noise: float = 1.0) -> Keypoints:
    pos, glob = m.fk()
    uv, _ = CAM.project(marker_positions(pos, glob, load_format("body25")))
    uv = uv + noise * torch.randn(uv.shape, generator=torch.Generator().manual_seed(0))
    return Keypoints(torch.cat([uv, torch.full_like(uv[..., :1], 0.9)], -1), "body25", m.fps, 1920, 1080)


@pytest.fixture(scope="module")
def case():
    m = walk()
    kp = observe(m)
    return m, kp, fit(kp, CAM, CFG)


def test_fit_recovers_the_pose(case):
    m, kp, out = case
    pa = metrics.pa_mpjpe(out.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
    assert pa < 40.0, pa
    assert out.batch == 1 and out.frames == 20 and out.fps == 30.0
    feet = out.joint_positions()[:, [J("left_foot"), J("right_foot")], 1]
    assert feet.min() > -0.05 and feet.min() < 0.1          # world frame: ground at y = 0
    assert abs(out.camera_height - 1.3) < 0.3


def test_fit_is_deterministic(case):
    _, kp, out = case
    again = fit(kp, CAM, CFG)
    assert torch.equal(again.root_pos, out.root_pos) and torch.equal(again.rot, out.rot)


def test_frames_without_detection_get_finite_poses():
    m = walk()
    kp = observe(m)
    kp.data[:, 8:13] = 0                                     # five frames with no detection
    out = fit(kp, CAM, CFG)
    joints = out.joint_positions()
    assert torch.isfinite(joints).all()
    # the gap is filled smoothly: no joint jumps more than 15 cm between frames
    assert (joints[1:] - joints[:-1]).norm(dim=-1).max() < 0.15


def test_one_frame_and_init_refinement():
    m = walk(T=1)
    kp = observe(m)
    out = fit(kp, CAM, FitConfig(iterations=(60, 60)))
    assert out.frames == 1 and torch.isfinite(out.joint_positions()).all()
    # refining a given (world-frame) motion with an anchor keeps it close and finite
    m20 = walk()
    kp20 = observe(m20)
    init = fit(kp20, CAM, FitConfig(iterations=(60, 60)))
    ref = fit(kp20, CAM, FitConfig(iterations=(50, 40)), init=init, anchor_weight=1.0)
    assert torch.isfinite(ref.root_pos).all()
    pa = metrics.pa_mpjpe(ref.joint_positions()[:, LIMBS], m20.joint_positions()[:, LIMBS])
    assert pa < 60.0, pa


def test_hinge_penalty_prefers_natural_bends():
    rest = neutral_pose()[None]
    bent, hyper = rest.clone(), rest.clone()
    bent[0, J("left_knee")] = axis_rotation("X", torch.tensor(0.8))
    hyper[0, J("left_knee")] = axis_rotation("X", torch.tensor(-0.8))
    assert hinge_penalty(hyper) > 10 * hinge_penalty(bent)


def test_keyframes_and_interpolation_are_exact_at_keys_and_linear_between():
    assert keyframes(10, 4).tolist() == [0, 4, 8, 9]                          # the last frame is always solved
    assert keyframes(9, 4).tolist() == [0, 4, 8]
    assert keyframes(1, 4).tolist() == [0] and keyframes(5, 1).tolist() == list(range(5))
    t = torch.arange(10, dtype=torch.float64)
    x = torch.stack([3 * t - 1, -t], -1)[None]                              # (1, 10, 2) linear in time
    idx = keyframes(10, 4)
    back = interpolate_frames(x[:, idx], idx, 10)
    assert torch.allclose(back, x, atol=1e-12)
    one = interpolate_frames(x[:, :1], torch.tensor([0]), 1)
    assert torch.equal(one, x[:, :1])


def test_motion_keyframes_round_trip():
    m = walk(T=13)
    idx = keyframes(13, 3)
    sub = motion_at(m, idx, m.fps / 3)
    assert sub.frames == len(idx) and sub.fps == 10.0
    up = motion_from_keyframes(sub, idx, 13, m.fps)
    assert up.frames == 13 and up.fps == m.fps
    assert torch.allclose(up.rot[:, idx], m.rot[:, idx], atol=1e-5)          # keyframes kept
    assert torch.allclose(up.root_pos, m.root_pos, atol=1e-5)                # the root moves linearly
    # between keyframes the rotations are proper and close to the motion's (smooth swing)
    R = up.rot.double()
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=R.dtype).expand_as(R), atol=1e-5)
    assert (up.rot - m.rot).abs().max() < 0.05


def test_keyframe_corrections_keep_the_detail_between_keyframes():
    g = torch.Generator().manual_seed(1)
    B, T = 2, 11
    base = Motion(torch.randn(B, T, 3, generator=g, dtype=torch.float64),
                  axis_angle_to_matrix(torch.randn(B, T, 22, 3, generator=g, dtype=torch.float64)),
                  torch.zeros(B, T, 4, dtype=torch.float64), torch.ones(B, 4, dtype=torch.float64), 30.0)
    idx = keyframes(T, 4)
    same = correction_from_keyframes(base, motion_at(base, idx, 7.5), idx)     # no change: base as it was
    assert torch.allclose(same.rot, base.rot, atol=1e-10) and torch.allclose(same.root_pos, base.root_pos)
    # one rigid change of every keyframe (a turn of every joint, a shift, new scales) reaches every frame
    dR = axis_angle_to_matrix(torch.tensor([0.3, -0.2, 0.5], dtype=torch.float64))
    fitted = replace(motion_at(base, idx, 7.5), root_pos=base.root_pos[:, idx] + torch.tensor([0.1, 0.0, -0.4]),
                     rot=dR @ base.rot[:, idx], scales=torch.full((B, 4), 1.1, dtype=torch.float64))
    out = correction_from_keyframes(base, fitted, idx)
    assert out.frames == T and torch.equal(out.scales, fitted.scales)
    assert torch.allclose(out.rot, dR @ base.rot, atol=1e-10)
    assert torch.allclose(out.root_pos, base.root_pos + torch.tensor([0.1, 0.0, -0.4], dtype=torch.float64))
    assert torch.allclose(out.rot[:, idx], fitted.rot, atol=1e-10)              # exact at the keyframes


def test_markers_are_affine_in_the_bone_scales():
    g = torch.Generator().manual_seed(0)
    B, T = 2, 5
    m = Motion(torch.randn(B, T, 3, generator=g, dtype=torch.float64),
               axis_angle_to_matrix(torch.randn(B, T, 22, 3, generator=g, dtype=torch.float64)),
               torch.zeros(B, T, 4), torch.rand(B, 4, generator=g, dtype=torch.float64) + 0.5, 30.0)
    fmt = load_format("body25")
    chains, fixed = group_chains(m, fmt)
    pos, glob = m.fk()
    ref = marker_positions(pos, glob, fmt, m.scales[:, :1].expand(-1, T))
    mine = m.root_pos[:, :, None] + fixed + (m.scales[:, None, 1:, None, None] * chains).sum(2)
    assert torch.allclose(mine, ref, atol=1e-10)


@pytest.mark.parametrize("T", [1, 3, 21])
def test_strided_fit_returns_every_frame(T):
    m = walk(T=T)
    kp = observe(m)
    out = fit(kp, CAM, FitConfig(iterations=(40, 40), stride=4))
    assert out.frames == T and torch.isfinite(out.joint_positions()).all()
    if T > 1:   # interpolated frames move smoothly: no joint jumps more than 15 cm between frames
        j = out.joint_positions()
        assert (j[1:] - j[:-1]).norm(dim=-1).max() < 0.15


@pytest.mark.parametrize("fine", [0, 20])
def test_coarse_to_fine_refinement_improves_a_perturbed_motion(fine):
    from dataclasses import replace
    m = walk(T=21)
    kp = observe(m)
    g = torch.Generator().manual_seed(1)
    noisy = replace(m, rot=m.rot @ axis_angle_to_matrix(0.25 * torch.randn(m.rot.shape[:-1], generator=g)))
    before = metrics.pa_mpjpe(noisy.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
    cfg = FitConfig(iterations=(30, fine), coarse_iterations=60)
    out = fit(kp, CAM, cfg, init=noisy, anchor_weight=0.01)
    assert out.frames == 21 and torch.isfinite(out.joint_positions()).all()
    after = metrics.pa_mpjpe(out.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
    assert after < 0.6 * before, (before, after)
    one = fit(observe(walk(T=1)), CAM, cfg, init=walk(T=1), anchor_weight=0.01)   # one frame: one keyframe
    assert one.frames == 1 and torch.isfinite(one.joint_positions()).all()


def test_fit_weighs_the_2d_alike_on_any_camera():
    # the same scene through a lens of a third the focal: the 2D is the same rays, a third the pixels; the
    # robust scale is in metres at the person (``FitConfig.sigma_m``), so the fit is the same
    m = walk(T=9)
    wide = Camera.from_image(1920, 1080, focal=800.0, pitch=-0.1)
    pos, glob = m.fk()
    outs = []
    for cam in (CAM, wide):
        uv, _ = cam.project(marker_positions(pos, glob, load_format("body25")))
        kp = Keypoints(torch.cat([uv, torch.full_like(uv[..., :1], 0.9)], -1), "body25", m.fps, 1920, 1080)
        outs.append(fit(kp, cam, FitConfig(iterations=(40, 40))).joint_positions())
    assert (outs[0] - outs[1]).norm(dim=-1).max() < 1e-3


def test_feet_unseen_marks_only_sustained_foot_occlusion():
    kp = observe(walk(T=30)).data.clone()
    kp[:, 10:25, list(FOOT_KEYPOINTS), 2] = 0              # feet hidden for half a second
    kp[:, 3, list(FOOT_KEYPOINTS), 2] = 0                  # and in one frame
    kp[:, 12:20, :10, 2] = 0                               # the upper body does not count
    unseen = feet_unseen(kp, load_format("body25"), fps=30.0)          # within 0.2 s = 6 frames
    assert unseen.shape == (1, 30)
    assert torch.nonzero(unseen[0]).flatten().tolist() == [16, 17, 18]


def test_refinement_depth_stage_moves_the_height_where_the_feet_are_hidden():
    # an init whose hips are 15 cm too high while the feet are not seen (a prior reading a legless body):
    # the 2D asks for them lower; the correction's height is held back there only by w_shift_acc_up
    m = walk(T=40)
    kp = observe(m, noise=0.5).data.clone()
    kp[:, 10:30, list(FOOT_KEYPOINTS), 2] = 0
    root = m.root_pos.clone()
    root[:, 10:30, 1] += 0.15
    init, fmt = replace(m, root_pos=root), load_format("body25")
    off = []
    for up in (FitConfig().w_shift_acc_up, FitConfig().w_shift_acc):
        cfg = FitConfig(iterations=(30, 0), w_shift_acc_up=up)
        shift, _ = fit_offset(kp, fmt, CAM, cfg, init, cfg.sigma_m * pixels_per_metre(kp, fmt, CAM))
        err = (init.root_pos + shift - m.root_pos)[0]                  # (T, 3)
        # the span's height error against that of the frames around it (depth and size trade off alike)
        off.append(float(err[14:26, 1].mean() - torch.cat([err[:8], err[32:]])[:, 1].mean()))
    assert abs(off[0]) < 0.1 and abs(off[0]) < 0.5 * abs(off[1]), off


def swap_frames(kp: Keypoints, frames: dict[int, list[int]]) -> Keypoints:
    """kp with the given frames' keypoints permuted: {frame: permutation}."""
    data = kp.data.clone()
    for t, perm in frames.items():
        data[:, t] = kp.data[:, t, perm]
    return replace(kp, data=data)


def test_aligned_reprojection_ignores_scale_and_shift_per_frame():
    g = torch.Generator().manual_seed(0)
    uv = torch.rand(2, 5, 25, 2, generator=g, dtype=torch.float64) * 100
    scale = torch.tensor([0.5, 2.0], dtype=torch.float64).view(2, 1, 1, 1)
    kp = torch.cat([uv * scale + torch.randn(2, 5, 1, 2, generator=g, dtype=torch.float64) * 50,
                    torch.full((2, 5, 25, 1), 0.9, dtype=torch.float64)], -1)
    assert aligned_reprojection(uv, kp, 10.0).abs().max() < 1e-12
    assert (aligned_reprojection(uv.flip(-2), kp, 10.0) > 1.0).all()      # points on the wrong keypoints cost


@pytest.mark.parametrize("name", ["body25", "coco18", "coco17", "halpe26", "mediapipe33"])
def test_mirror_permutations_are_involutions_of_every_format(name):
    fmt = load_format(name)
    for perm in mirror_permutations(fmt):
        assert [perm[p] for p in perm] == list(range(len(perm)))           # trading twice: as given
    every, legs, arms = mirror_permutations(fmt)
    assert len({tuple(every), tuple(legs), tuple(arms), tuple(range(len(every)))}) == 4
    assert all(legs[k] == k or fmt.joints[k] in LEG_JOINTS for k in range(len(legs)))
    assert all(arms[k] == k or fmt.joints[k] in ARM_JOINTS for k in range(len(arms)))


def test_swapped_back_trades_back_exactly_the_swapped_frames():
    m = walk()
    kp = observe(m)
    fmt = load_format("body25")
    every, legs, arms = mirror_permutations(fmt)
    knee, wrist = fmt.names.index("LKnee"), fmt.names.index("LWrist")
    assert legs[knee] == fmt.flip[knee] and legs[wrist] == wrist
    assert arms[wrist] == fmt.flip[wrist] and arms[knee] == knee
    bad = swap_frames(kp, {5: every, 6: every, 12: legs, 17: arms})
    out = swapped_back(bad.data, fmt, CAM, m, torch.tensor([30.0]), 0.8)
    assert torch.equal(out, kp.data)
    assert torch.equal(swapped_back(kp.data, fmt, CAM, m, torch.tensor([30.0]), 0.8), kp.data)   # nothing to trade


def test_refinement_reads_swapped_frames_traded_back():
    """``reconstruct.refine`` passes its config's ratio to the fit, which trades back whole-body swaps."""
    from seqprior.reconstruct import ReconstructConfig, refine
    m = walk()
    at = [6, 7, 14]
    bad = swap_frames(observe(m), {t: list(load_format("body25").flip) for t in at})
    errs = []
    for ratio in (0.0, ReconstructConfig().refine_swap_ratio):
        # the pose smoothness alone takes part of three single-frame swaps out (63.7 -> 39.0 mm): off, so
        # that the trade is what is measured
        cfg = replace(ReconstructConfig(), refine_swap_ratio=ratio, refine_root_iters=30, refine_iters=40,
                      refine_pose_smoothness=0.0)
        out = refine(m, bad, CAM, cfg)
        errs.append(metrics.pa_mpjpe(out.joint_positions()[at][:, LIMBS], m.joint_positions()[at][:, LIMBS]))
    assert errs[1] < 0.6 * errs[0], errs                      # 63.7 -> 34.4 mm when written


def test_refinement_pose_smoothness_takes_the_2d_jitter_out_of_the_poses():
    """``refine_pose_smoothness`` weighs the joints' acceleration about the root: on noisy 2D the poses
    jitter less and the whole-clip placement is no worse (the root's path is not held back)."""
    from seqprior.reconstruct import ReconstructConfig, refine
    m = walk(T=40)
    kp = observe(m, noise=8.0)
    gt = m.joint_positions()[:, LIMBS]
    pose_acc, wa = [], []
    for w in (0.0, ReconstructConfig().refine_pose_smoothness):
        cfg = replace(ReconstructConfig(), refine_pose_smoothness=w, refine_root_iters=30, refine_iters=40)
        j = refine(m, kp, CAM, cfg).joint_positions()
        pose_acc.append(metrics.accel_error(j[:, LIMBS] - j[:, :1], gt - m.joint_positions()[:, :1]))
        wa.append(metrics.wa_mpjpe(j[:, LIMBS], gt))
    assert pose_acc[1] < 0.8 * pose_acc[0], pose_acc          # 4.07 -> 2.69 mm / frame^2 when written
    assert wa[1] < wa[0] + 1.0, wa                             # 48.9 -> 44.4 mm


def test_keypoint_weights_scale_only_the_heel_toe_and_unslotted_confidences():
    from seqprior.fit import weighted_keypoints
    cfg = FitConfig(foot_keypoint_weight=0.3, unslotted_keypoint_weight=0.0)
    body25 = load_format("body25")
    kp = torch.rand(1, 5, 25, 3, generator=torch.Generator().manual_seed(0))
    out = weighted_keypoints(kp, body25, cfg)
    feet = [body25.names.index(n) for n in ("LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")]
    rest = [k for k in range(25) if k not in feet]
    assert torch.allclose(out[..., feet, 2], 0.3 * kp[..., feet, 2])
    assert torch.equal(out[..., rest, :], kp[..., rest, :]) and torch.equal(out[..., :2], kp[..., :2])
    coco17 = load_format("coco17")                           # no foot keypoints, all slotted: nothing to weigh
    kp17 = torch.rand(1, 5, 17, 3)
    assert torch.equal(weighted_keypoints(kp17, coco17, cfg), kp17)
    mp = load_format("mediapipe33")
    kp33 = torch.rand(1, 5, 33, 3) + 0.1
    out33 = weighted_keypoints(kp33, mp, cfg)[..., 2]
    for k, name in enumerate(mp.names):
        want = 0.3 if name.endswith(("heel", "foot_index")) else 0.0 if name.startswith("mouth") or \
            name.endswith(("pinky", "_index", "thumb", "_inner", "_outer")) else 1.0
        assert torch.allclose(out33[..., k], want * kp33[..., k, 2]), name
    assert torch.equal(weighted_keypoints(kp33, mp, FitConfig()), kp33)   # the fit's defaults: as given


def test_refinement_trusts_heels_and_toes_less_where_the_2d_puts_them_on_the_joints():
    """A converter from mocap puts the heels and toes on the ankle and toe joints, not on the foot's surface
    where the calibrated markers are: held to them at full weight the refinement bends the legs and moves
    the body; ``refine_foot_keypoints`` lets the ankles and knees decide."""
    from seqprior.keypoint_formats import convention_shifts
    from seqprior.reconstruct import ReconstructConfig, refine
    m = walk(T=40)
    pos, glob = m.fk()
    feet_on_joints = convention_shifts()[2]                  # the heel and toe group (CONVENTION_GROUPS)
    uv, _ = CAM.project(marker_positions(pos, glob, load_format("body25"), residual=feet_on_joints))
    uv = uv + torch.randn(uv.shape, generator=torch.Generator().manual_seed(0))
    kp = Keypoints(torch.cat([uv, torch.full_like(uv[..., :1], 0.9)], -1), "body25", m.fps, 1920, 1080)
    gt = m.joint_positions()[:, LIMBS]
    pa, wa = [], []
    for w in (1.0, ReconstructConfig().refine_foot_keypoints):
        cfg = replace(ReconstructConfig(), refine_foot_keypoints=w, refine_root_iters=30, refine_iters=40)
        j = refine(m, kp, CAM, cfg).joint_positions()[:, LIMBS]
        pa.append(metrics.pa_mpjpe(j, gt))
        wa.append(metrics.wa_mpjpe(j, gt))
    assert pa[1] < 0.9 * pa[0], pa                           # 34.8 -> 28.2 mm when written
    assert wa[1] < 0.9 * wa[0], wa                           # 42.4 -> 35.0 mm
