"""The lifter: shapes and root at the origin, a tiny overfit, resume, attaching to a prior, its use in
reconstruction (visibility weights, the joint-target term of the fit)."""
from dataclasses import replace

import pytest
import torch

from seqprior.checkpoint import load_checkpoint
from seqprior.config import get_preset, with_overrides
from seqprior.data import TrainingData
from seqprior.fit import JointTargets, joint_target_penalty
from seqprior.lifter import Lifter, LifterConfig, lifter_loss
from seqprior.lifter_training import (LifterRun, LifterTrainConfig, LifterTrainer, attach_lifter, lifter_targets,
                                      lifter_weights)
from seqprior.prior import Prior
from seqprior.reconstruct import joint_visibility
from seqprior.training import Trainer

TINY = LifterConfig(width=32, dilations=(1, 2), dropout=0.0)


def _run(steps=4):
    data = with_overrides(get_preset("tiny"), data={"batch_size": 4}).data
    return LifterRun(TINY, LifterTrainConfig(steps=steps, warmup=1, val_every=100, ckpt_every=2, val_windows=4,
                                             stats_batches=1), data)


def test_output_shape_root_at_origin_and_any_length():
    torch.manual_seed(0)
    m = Lifter(TINY)
    torch.nn.init.normal_(m.out.weight)
    for T in (1, 7, 40):
        rays = torch.nn.functional.normalize(torch.randn(2, T, 25, 3) + torch.tensor([0, 0, 4.0]), dim=-1)
        out = m(rays, torch.ones(2, T, 25))
        assert out.shape == (2, T, 22, 3) and torch.isfinite(out).all()
        assert out[..., 0, :].abs().max() == 0


def test_tiny_overfit_reduces_loss():
    batch = TrainingData(get_preset("tiny").data, seed=0).batch(torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    m = Lifter(TINY)
    m.set_condition_stats(batch.rays, batch.vis)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    losses = []
    for _ in range(60):
        loss = lifter_loss(m(batch.rays, batch.vis), lifter_targets(batch))
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sum(losses[-5:]) < 0.6 * sum(losses[:5])


def test_resume_matches_uninterrupted_and_attach_loads_with_the_prior(tmp_path):
    quiet = dict(log=lambda *a: None)
    full = LifterTrainer(_run(), tmp_path / "full", **quiet)
    full.run()
    killed = LifterTrainer(_run(), tmp_path / "killed", **quiet)
    killed.run(stop_at=2)
    resumed = LifterTrainer(_run(), tmp_path / "killed", resume=True, **quiet)
    assert resumed.step == 2
    result = resumed.run()
    for a, b in zip(full.model.state_dict().values(), resumed.model.state_dict().values()):
        assert torch.equal(a, b)
    done = LifterTrainer(_run(), tmp_path / "killed", resume=True, **quiet).run()   # finished: nothing to do
    assert done["step"] == result["step"] and done["loss"] == result["loss"]
    tuned = LifterTrainer(_run(), tmp_path / "tuned", init=tmp_path / "full" / "last.pt", **quiet)
    assert tuned.step == 0
    for a, b in zip(full.model.state_dict().values(), tuned.model.state_dict().values()):
        assert torch.equal(a, b)                                      # fine-tuning starts at its weights
    other = replace(_run(), lifter=replace(_run().lifter, width=_run().lifter.width * 2))
    with pytest.raises(ValueError, match="lifter config differs"):
        LifterTrainer(other, tmp_path / "wide", init=tmp_path / "full" / "last.pt", **quiet)
    p = with_overrides(get_preset("tiny"), train={"steps": 1, "ckpt_every": 1, "val_every": 100})
    Trainer(p, tmp_path / "prior", device="cpu", **quiet).run()
    attach_lifter(tmp_path / "prior" / "last.pt", tmp_path / "full" / "last.pt", tmp_path / "both.pt")
    assert "lifter" in load_checkpoint(tmp_path / "both.pt")
    prior = Prior.load(tmp_path / "both.pt")
    assert prior.lifter is not None and Prior.load(tmp_path / "prior" / "last.pt").lifter is None
    for a, b in zip(prior.lifter.state_dict().values(), full.model.state_dict().values()):
        assert torch.allclose(a, b.float(), atol=1e-2, rtol=1e-2)     # fp16 storage


def test_weight_averaging_is_the_mean_of_the_steps_and_resumes(tmp_path):
    quiet = dict(log=lambda *a: None)
    run = replace(_run(steps=5), train=replace(_run().train, steps=5, average_from=3, ckpt_every=1))
    stepwise = LifterTrainer(run, tmp_path / "stepwise", **quiet)
    seen = []
    for stop in (3, 4, 5):
        stepwise.run(stop_at=stop)
        seen.append({k: v.clone() for k, v in stepwise.model.state_dict().items()})
    assert stepwise.averaged_count == 3
    for k, v in stepwise.lifter.state_dict().items():
        assert torch.allclose(v, sum(w[k] for w in seen) / 3, atol=1e-6)
    changed = [k for k in seen[0] if not torch.equal(seen[0][k], seen[2][k])]
    assert changed and not all(torch.equal(stepwise.lifter.state_dict()[k], seen[2][k]) for k in changed)
    saved = load_checkpoint(tmp_path / "stepwise" / "last.pt")
    for k, v in stepwise.lifter.state_dict().items():
        assert torch.equal(saved["lifter"]["weights"][k], v)              # the averaged lifter is what ships
        assert torch.equal(saved["train_weights"][k], seen[2][k])
    for stop in (2, 4):                     # killed before averaging began, and with two steps averaged
        killed = LifterTrainer(run, tmp_path / f"killed{stop}", **quiet)
        killed.run(stop_at=stop)
        resumed = LifterTrainer(run, tmp_path / f"killed{stop}", resume=True, **quiet)
        assert resumed.averaged_count == max(0, stop - 2)
        resumed.run()
        for a, b in zip(stepwise.lifter.state_dict().values(), resumed.lifter.state_dict().values()):
            assert torch.equal(a, b)
    with pytest.raises(ValueError, match="average_from"):
        LifterTrainConfig(average_from=-1)


def test_joint_visibility_follows_the_keypoints():
    vis = torch.ones(3, 25)
    vis[1, [13, 14, 19, 20, 21]] = 0        # left knee, ankle and foot keypoints
    jv = joint_visibility(vis)
    assert jv.shape == (3, 22)
    from seqprior.skeleton import JOINT_NAMES
    for name in ("left_knee", "left_ankle", "left_foot"):
        assert jv[1, JOINT_NAMES.index(name)] == 0 and jv[0, JOINT_NAMES.index(name)] == 1
    assert jv[1, JOINT_NAMES.index("right_knee")] == 1
    assert joint_visibility(torch.zeros(2, 25)).abs().sum() == 0


def test_hidden_joints_weigh_more_in_the_lifter_loss():
    g = torch.Generator().manual_seed(0)
    pred, target = torch.randn(2, 4, 22, 3, generator=g), torch.randn(2, 4, 22, 3, generator=g)
    vis = torch.ones(2, 4, 25)
    vis[0, :, [13, 14, 19, 20, 21]] = 0                         # left leg hidden in the first window
    batch = type("B", (), {"vis": vis})()
    assert lifter_weights(batch, 1.0) is None
    w = lifter_weights(batch, 3.0)
    from seqprior.skeleton import JOINT_NAMES
    knee = JOINT_NAMES.index("left_knee")
    assert w[0, :, knee].eq(3.0).all() and w[1].eq(1.0).all()
    assert torch.allclose(lifter_loss(pred, target, torch.ones(2, 4, 22)), lifter_loss(pred, target))
    # only the knee weighted: the loss is the knee's mean error
    only = torch.zeros(2, 4, 22)
    only[..., knee] = 1
    assert torch.allclose(lifter_loss(pred, target, only), (pred - target)[..., knee, :].norm(dim=-1).mean())


def test_joint_target_penalty_zero_at_target_and_finite_gradient():
    pos = torch.randn(2, 5, 22, 3, dtype=torch.float64)
    rel = pos - pos[..., :1, :]
    t = JointTargets(rel, torch.ones(2, 5, 22, dtype=torch.float64), 1.0)
    assert joint_target_penalty(pos + 3.0, t) < 1e-20        # root-relative: translation free
    moved = pos.clone().requires_grad_(True)
    v = joint_target_penalty(moved + 0.1 * torch.randn_like(pos), t)
    v.backward()
    assert v > 0 and torch.isfinite(moved.grad).all()
    zero_w = JointTargets(rel + 1.0, torch.zeros(2, 5, 22, dtype=torch.float64), 1.0)
    assert joint_target_penalty(pos, zero_w) == 0


def _prior_with_random_lifter(tiny_checkpoint, path) -> Prior:
    from seqprior.checkpoint import save_checkpoint
    torch.manual_seed(0)
    lifter = Lifter(TINY)
    torch.nn.init.normal_(lifter.out.weight, std=0.05)
    ck = load_checkpoint(tiny_checkpoint)
    ck["lifter"] = {"config": TINY.to_dict(), "weights": lifter.state_dict()}
    save_checkpoint(path, {k: v for k, v in ck.items() if k not in ("schema_version", "kind")})
    return Prior.load(path)


def test_reconstruct_uses_the_lifter_where_joints_are_seen(tiny_checkpoint, tmp_path):
    from dataclasses import replace

    from seqprior.reconstruct import ReconstructConfig, lift_targets, observation_rays
    from tests.test_prior import _keypoints
    prior = _prior_with_random_lifter(tiny_checkpoint, tmp_path / "with_lifter.pt")
    kp, cam = _keypoints(20, persons=1)
    kp.data[:, 5] = 0                                             # an empty frame: weight 0 there
    rays, vis = observation_rays(kp.canonical().float(), cam)
    targets = lift_targets(prior, rays, vis, joint_visibility(vis.clamp(0, 1)), ReconstructConfig())
    assert targets.weight[0, 5].abs().sum() == 0 and targets.weight[0, 4].min() > 0
    dist = []
    for w in (0.0, 200.0):
        # with the pose terms and the 2D's robust scale (40 px on this camera: 0.174 m at the person) as when
        # the bound was set: without the pose terms the unpulled result starts closer to the random lifter's
        # joints (0.306 vs 0.329 m), at 0.085 m too (0.320), and the pulled one ends the same (0.260)
        cfg = replace(ReconstructConfig(), lift_weight=w, refine_iters=40, refine_pose_terms=True,
                      refine_sigma_m=0.174)
        out = prior.reconstruct(kp, cam, steps=2, seed=0, cfg=cfg)
        assert torch.isfinite(out.joint_positions()).all()
        j = out.fk()[0].detach()
        # compare in the gravity view (world differs by a vertical shift only): root-relative joints
        d = ((j - j[..., :1, :]) - targets.joints).norm(dim=-1)[0, [0, 1, 2, 3, 4, 6, 7, 8, 9]]
        dist.append(float(d.mean()))
    assert dist[1] < 0.8 * dist[0]
    again = prior.reconstruct(kp, cam, steps=2, seed=0, cfg=cfg)
    assert torch.equal(again.joint_positions(), out.joint_positions())


def test_lift_targets_correct_only_the_joints_of_a_long_unseen_span(tiny_checkpoint, tmp_path):
    from dataclasses import replace

    from seqprior.keypoint_formats import CANONICAL
    from seqprior.reconstruct import ReconstructConfig, lift_targets, observation_rays
    from tests.test_prior import _keypoints
    prior = _prior_with_random_lifter(tiny_checkpoint, tmp_path / "with_lifter.pt")
    kp, cam = _keypoints(40, persons=1)
    rays, vis = observation_rays(kp.canonical().float(), cam)
    wrist = CANONICAL.names.index("RWrist")
    vis[0, 10:30, wrist] = 0                                      # the right hand unseen for 20 frames
    vis[0, 3:6, CANONICAL.names.index("LWrist")] = 0             # the left for 3 (too short)
    seen = joint_visibility(vis.clamp(0, 1))
    on = lift_targets(prior, rays, vis, seen, ReconstructConfig())
    off = lift_targets(prior, rays, vis, seen, replace(ReconstructConfig(), lift_border_frames=0))
    changed = (on.joints - off.joints).norm(dim=-1) > 0                           # (1, T, 22)
    hand = CANONICAL.joints[wrist]
    assert changed[0, 10:30, hand].all() and changed.sum() == 20
    assert torch.isfinite(on.joints).all() and torch.equal(on.weight, off.weight)


def test_blend_with_targets_reaches_reachable_joints_and_keeps_what_is_unseen():
    from seqprior.fit import JointTargets
    from seqprior.reconstruct import blend_with_targets
    from seqprior.synthetic import SyntheticConfig, generate
    m = generate(2, SyntheticConfig(frames=6), torch.Generator().manual_seed(3))[0]
    first, second = m[0:1], m[1:2]
    second = type(m)(first.root_pos, second.rot.clone(), first.contacts, first.scales, m.fps)
    second.rot[:, :, 0] = first.rot[:, :, 0]                       # same root: only the pose differs
    goal = second.fk()[0]
    goal = goal - goal[..., :1, :]
    full = JointTargets(goal, torch.ones(1, 6, 22), 1.0)
    out = blend_with_targets(first, full, 1.0)
    j = out.fk()[0]
    assert ((j - j[..., :1, :]) - goal).norm(dim=-1).max() < 1e-3
    same = blend_with_targets(first, full, 0.0)
    assert (same.fk()[0] - first.fk()[0]).abs().max() < 1e-4
    unseen = blend_with_targets(first, JointTargets(goal, torch.zeros(1, 6, 22), 1.0), 1.0)
    assert (unseen.fk()[0] - first.fk()[0]).abs().max() < 1e-4
    inferred = blend_with_targets(first, JointTargets(goal, torch.zeros(1, 6, 22), 1.0), 0.0, mix_hidden=1.0)
    j = inferred.fk()[0]
    assert ((j - j[..., :1, :]) - goal).norm(dim=-1).max() < 1e-3   # unseen joints follow with mix_hidden
    assert torch.equal(out.root_pos, first.root_pos)


def test_smooth_in_time_keeps_constants_and_lines_and_damps_jitter():
    from seqprior.motion import smooth_in_time, smooth_motion
    from seqprior.synthetic import SyntheticConfig, generate
    m = generate(1, SyntheticConfig(frames=12), torch.Generator().manual_seed(0))[0]
    sm = smooth_motion(m, 2)
    eye = torch.eye(3).expand_as(sm.rot)
    assert torch.allclose(sm.rot @ sm.rot.transpose(-1, -2), eye, atol=1e-5) and torch.equal(sm.scales, m.scales)
    t = torch.arange(20.0)
    const, line = torch.full((2, 20, 3), 1.5), (0.1 * t)[None, :, None].expand(2, 20, 3)
    assert torch.allclose(smooth_in_time(const, 3), const)
    assert torch.allclose(smooth_in_time(line, 2)[:, 2:-2], line[:, 2:-2], atol=1e-6)   # ends replicate
    jitter = line + 0.05 * (-1.0) ** t[None, :, None]
    acc = lambda x: (x[:, 2:] - 2 * x[:, 1:-1] + x[:, :-2]).abs().mean()  # noqa: E731
    assert acc(smooth_in_time(jitter, 2)) < 0.2 * acc(jitter)
    assert smooth_in_time(jitter, 0) is jitter


def _half_turn_twist(T: int = 6):
    """float64 motion whose left ankle turns half a turn (3.12 rad) about the (oblique) bone to the toes
    from frame 2 to frame 3: no joint moves at all."""
    from seqprior.motion import Motion
    from seqprior.rotations import axis_angle_to_matrix
    from seqprior.skeleton import JOINT_NAMES, scaled_offsets
    ankle, foot = JOINT_NAMES.index("left_ankle"), JOINT_NAMES.index("left_foot")
    f64 = dict(dtype=torch.float64)
    rot = torch.eye(3, **f64).repeat(1, T, 22, 1, 1)
    rot[0, :, ankle] = axis_angle_to_matrix(torch.tensor([0.3, 0.2, 0.1], **f64))
    bone = scaled_offsets(torch.ones(1, 4, **f64))[0, foot]                      # in the ankle's frame
    rot[0, 3:, ankle] = rot[0, 3:, ankle] @ axis_angle_to_matrix(bone / bone.norm() * 3.12)
    return Motion(torch.zeros(1, T, 3, **f64), rot, torch.zeros(1, T, 4, **f64), torch.ones(1, 4, **f64), 30.0)


def test_smoothing_a_half_turn_twist_moves_no_joint_below_it():
    # smoothing must not turn the twist into a bend (the 6D average did so: a wrist 0.96 m off for a
    # frame in the dance example)
    from seqprior.motion import smooth_in_time, smooth_motion
    from seqprior.rotations import matrix_to_rot6d, rot6d_to_matrix
    m = _half_turn_twist()
    joints = m.fk()[0]
    assert torch.allclose(joints[:, 3], joints[:, 2], atol=1e-9)                 # the twist moved nothing
    assert (smooth_motion(m, 3).fk()[0] - joints).norm(dim=-1).max() < 1e-6
    bent = replace(m, rot=rot6d_to_matrix(smooth_in_time(matrix_to_rot6d(m.rot), 3))).fk()[0]
    assert (bent - joints).norm(dim=-1).max() > 0.02                             # what the 6D average did


def test_smoothing_a_twist_the_child_undoes_makes_no_jump():
    # from frame 3 on the knee is turned 3.0 rad about its bone to the ankle (which moves no joint) and
    # the ankle's local rotation turned back by 3.3 rad about it: only the foot turns, by 0.3 rad. The
    # ankle's local change, over half a turn, has its log the other way round, so smoothing each local
    # rotation on its own turns knee and ankle the same way (a 0.71 m jump in the dance example)
    from seqprior.motion import Motion, smooth_motion, smooth_rotations
    from seqprior.rotations import axis_angle_to_matrix
    from seqprior.skeleton import JOINT_NAMES, scaled_offsets
    T, knee, ankle = 6, JOINT_NAMES.index("left_knee"), JOINT_NAMES.index("left_ankle")
    f64 = dict(dtype=torch.float64)
    rot = torch.eye(3, **f64).repeat(1, T, 22, 1, 1)
    rot[0, :, knee] = axis_angle_to_matrix(torch.tensor([0.6, 0.1, -0.2], **f64))
    rot[0, :, ankle] = axis_angle_to_matrix(torch.tensor([-0.3, 0.4, 0.2], **f64))
    bone = scaled_offsets(torch.ones(1, 4, **f64))[0, ankle]
    axis = bone / bone.norm()                                                    # in the knee's frame
    rot[0, 3:, knee] = rot[0, 3:, knee] @ axis_angle_to_matrix(axis * 3.0)
    rot[0, 3:, ankle] = axis_angle_to_matrix(axis * -3.3) @ rot[0, 3:, ankle]
    m = Motion(torch.zeros(1, T, 3, **f64), rot, torch.zeros(1, T, 4, **f64), torch.ones(1, 4, **f64), 30.0)
    step = lambda j: (j[:, 1:] - j[:, :-1]).norm(dim=-1).max()  # noqa: E731  largest per-frame joint move
    joints = m.fk()[0]
    assert step(smooth_motion(m, 3).fk()[0]) <= step(joints) + 1e-9
    apart = replace(m, rot=smooth_rotations(m.rot, 3)).fk()[0]
    assert step(apart) > 2 * step(joints)                                        # each local rotation alone


def test_interpolating_and_resampling_a_half_turn_twist_moves_no_joint_below_it():
    # keyframes spread to the frames between (the fit's stride) and resampling to another frame rate
    # turn the twist about the bone too, never through a bend
    from seqprior.motion import keyframes, motion_at, motion_from_keyframes, resample_motion
    m = _half_turn_twist()
    still = m.fk()[0][:, :1]                                                     # (1, 1, 22, 3): every frame
    idx = keyframes(m.frames, 3)                                                 # 0, 3, 5: the twist between 0 and 3
    up = motion_from_keyframes(motion_at(m, idx, 10.0), idx, m.frames, 30.0)
    assert (up.fk()[0] - still).norm(dim=-1).max() < 1e-9
    for fps in (60.0, 24.0):
        assert (resample_motion(m, fps).fk()[0] - still).norm(dim=-1).max() < 1e-9


def test_mirror_averaged_lift_is_mirror_equivariant():
    from seqprior.keypoint_formats import CANONICAL
    from seqprior.lifter import lift_mirrored
    from seqprior.skeleton import SKELETON
    torch.manual_seed(1)
    m = Lifter(TINY).eval()
    torch.nn.init.normal_(m.out.weight, std=0.1)
    rays = torch.nn.functional.normalize(torch.randn(1, 9, 25, 3) * 0.2 + torch.tensor([0, 0, 1.0]), dim=-1)
    vis = (torch.rand(1, 9, 25) > 0.2).float()
    sx = torch.tensor([-1.0, 1.0, 1.0])
    with torch.no_grad():
        out = lift_mirrored(m, rays, vis)
        mirrored = lift_mirrored(m, rays[..., list(CANONICAL.flip), :] * sx, vis[..., list(CANONICAL.flip)])
        plain = m(rays, vis)
    assert torch.allclose(mirrored, out[..., list(SKELETON.mirror), :] * sx, atol=1e-5)
    assert not torch.allclose(out, plain, atol=1e-4)       # the plain lifter is not symmetric by itself


def test_several_hypotheses_keep_the_sample_closest_to_the_targets(tiny_checkpoint):
    """With four draws per window, the one whose joints are the targets (draw 2, not the first) is kept."""
    from seqprior.losses import fk_features
    from seqprior.motion import FEATURE_DIM
    from seqprior.reconstruct import ReconstructConfig, observation_rays, prior_motion
    from test_prior import _keypoints
    prior = Prior.load(tiny_checkpoint)
    kp, cam = _keypoints(prior.window)                            # one window: no blending
    rays, vis = observation_rays(kp.canonical().float(), cam)
    W = prior.window
    # the four draws as prior_motion makes them (the window repeated, the same generator)
    draws = prior.denoise_windows(rays.repeat(4, 1, 1, 1), vis.repeat(4, 1, 1), torch.zeros(4, W, FEATURE_DIM),
                                  torch.zeros(4, W, FEATURE_DIM, dtype=torch.bool), 2, torch.Generator().manual_seed(0))
    pos = fk_features(draws[2:3], torch.ones(1, 4))[0]
    targets = JointTargets(pos - pos[..., :1, :], torch.ones(1, W, 22), 1.0)
    kept = prior_motion(prior, rays, vis, 2, 0, replace(ReconstructConfig(), hypotheses=4, sample_noise=1.0), targets)
    assert not torch.allclose(draws[0], draws[2], atol=1e-3)       # the draws differ
    assert torch.allclose(kept, draws[2:3], atol=1e-5)
