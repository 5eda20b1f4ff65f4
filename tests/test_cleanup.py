"""Post-processing of generated motion: seams, root foot lock, leg IK planting."""
from dataclasses import replace

import torch

from seqprior.cleanup import (close_seams, ease_in, lock_feet, plant_feet, two_bone_ik, unknown_runs)
from seqprior.ground import CONTACT_JOINTS, foot_clearance
from seqprior.rotations import axis_angle_to_matrix
from seqprior.synthetic import SyntheticConfig, generate


def _walks(n=2, frames=60, seed=0):
    return generate(n, SyntheticConfig(frames=frames), torch.Generator().manual_seed(seed))[0]


def _stance_slide(motion):
    """Mean horizontal speed (m/s) of contact joints in frames the motion's own contacts mark."""
    feet = motion.fk()[0][:, :, CONTACT_JOINTS]
    v = (feet[:, 1:, :, [0, 2]] - feet[:, :-1, :, [0, 2]]).norm(dim=-1) * motion.fps
    c = (motion.contacts[:, 1:] > 0.5) & (motion.contacts[:, :-1] > 0.5)
    return float(v[c].mean())


def test_unknown_runs_and_ease_in():
    k = torch.tensor([True, False, False, True, True, False])
    assert unknown_runs(k) == [(1, 3), (5, 6)]
    assert unknown_runs(torch.ones(3, dtype=torch.bool)) == []
    w = ease_in(torch.tensor([[False, True, True, True, True]]), 2)
    assert torch.allclose(w, torch.tensor([[0, 1 / 3, 2 / 3, 1, 1]], dtype=w.dtype))


def test_close_seams_keeps_known_frames_and_removes_the_jump():
    m = _walks(1)
    T = m.frames
    known = torch.zeros(1, T, 22, dtype=torch.bool)
    known[:, :15] = known[:, -15:] = True
    turn = axis_angle_to_matrix(torch.tensor([0.0, 0.6, 0.0]))
    gen = replace(m, root_pos=m.root_pos + torch.tensor([0.5, 0.2, -0.4]), rot=turn @ m.rot)
    gen = replace(gen, root_pos=torch.where(known[..., :1], m.root_pos, gen.root_pos),
                  rot=torch.where(known[..., None, None], m.rot, gen.rot))
    out = close_seams(gen, m, known)
    assert torch.equal(out.root_pos[:, :15], m.root_pos[:, :15]) and torch.equal(out.rot[:, -15:], m.rot[:, -15:])
    step = lambda x: (x.fk()[0][:, 1:] - x.fk()[0][:, :-1]).norm(dim=-1).amax(-1)[0]  # noqa: E731
    before, after, truth = step(gen), step(out), step(m)
    for seam in (14, T - 16):
        assert before[seam] > 0.3
        assert after[seam] < truth[seam] + 0.03


def test_lock_feet_removes_a_root_drift_and_respects_fixed_frames():
    m = _walks(2)
    drift = torch.zeros_like(m.root_pos)
    drift[..., 0] = torch.arange(m.frames, dtype=drift.dtype) * 0.01          # 0.3 m/s of sliding
    slid = replace(m, root_pos=m.root_pos + drift)
    free = torch.ones(2, m.frames, dtype=torch.bool)
    free[:, :5] = False
    out = lock_feet(slid, free=free)
    assert _stance_slide(out) < 0.5 * _stance_slide(slid)
    assert torch.equal(out.root_pos[:, :5], slid.root_pos[:, :5])
    sole = out.fk()[0][:, :, CONTACT_JOINTS, 1] - foot_clearance(out.scales)[:, None]
    assert float(sole.min()) > -0.03


def test_two_bone_ik_reaches_a_reachable_target_and_keeps_bone_lengths():
    g = torch.Generator().manual_seed(0)
    hip = torch.zeros(64, 3, dtype=torch.float64)
    knee = hip + torch.nn.functional.normalize(torch.randn(64, 3, generator=g, dtype=torch.float64), dim=-1) * 0.4
    ankle = knee + torch.nn.functional.normalize(torch.randn(64, 3, generator=g, dtype=torch.float64), dim=-1) * 0.4
    target = torch.nn.functional.normalize(torch.randn(64, 3, generator=g, dtype=torch.float64), dim=-1) * 0.5
    hinge = torch.tensor([1.0, 0, 0], dtype=torch.float64).expand(64, 3)
    R_hip, R_knee = two_bone_ik(hip, knee, ankle, target, hinge)
    new_knee = hip + (R_hip @ (knee - hip)[..., None])[..., 0]
    new_ankle = new_knee + (R_hip @ R_knee @ (ankle - knee)[..., None])[..., 0]
    assert torch.allclose(new_ankle, target, atol=1e-6)
    assert torch.allclose((new_knee - hip).norm(dim=-1), torch.full((64,), 0.4, dtype=torch.float64))


def test_plant_feet_stops_leg_sliding_and_keeps_feet_above_ground():
    m = _walks(2, seed=3)
    g = torch.Generator().manual_seed(1)
    wobble = axis_angle_to_matrix(0.15 * torch.randn(2, m.frames, 3, generator=g))   # jittery hips
    rot = m.rot.clone()
    rot[:, :, [1, 2]] = wobble[:, :, None] @ rot[:, :, [1, 2]]
    noisy = replace(m, rot=rot)
    out = plant_feet(noisy)
    assert _stance_slide(out) < 0.5 * _stance_slide(noisy)
    sole = out.fk()[0][:, :, CONTACT_JOINTS, 1] - foot_clearance(out.scales)[:, None]
    assert float(sole.min()) > -1e-3
    assert torch.equal(out.root_pos, noisy.root_pos)


def test_lock_feet_long_motion_in_stretches_moves_like_one_solve():
    from seqprior.cleanup import FootLockConfig
    m = _walks(1, frames=150, seed=5)
    drift = torch.zeros_like(m.root_pos)
    drift[..., 2] = torch.arange(m.frames, dtype=drift.dtype) * 0.008
    slid = replace(m, root_pos=m.root_pos + drift)
    whole = lock_feet(slid, cfg=FootLockConfig(segment=400))
    parts = lock_feet(slid, cfg=FootLockConfig(segment=64))        # 4 stretches, cross-faded
    assert _stance_slide(parts) < 0.5 * _stance_slide(slid)
    vel = lambda m: m.root_pos[:, 1:] - m.root_pos[:, :-1]  # noqa: E731  (a constant offset is free)
    assert float((vel(parts) - vel(whole)).norm(dim=-1).max()) < 0.01
