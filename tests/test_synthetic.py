"""Procedural synthetic motion: joint-angle signs, IK exactness, vocabulary, physical plausibility,
smooth transitions, determinism, valid rotations, the look command."""
from dataclasses import replace

import pytest
import torch

from seqprior.rotations import axis_rotation
from seqprior.skeleton import SKELETON, forward_kinematics, scaled_offsets
from seqprior.synthetic import (ACTIONS, SyntheticConfig, SyntheticError, elbow_flexion, generate, hip_flexion,
                                knee_flexion, measure_plausibility, spine_rotation)
from seqprior.synthetic.anatomy import KNEE_MAX, left_shoulder, leg_ik, mirror

I = SKELETON.index


def _pose(**local) -> torch.Tensor:
    """Joint positions (22, 3) of the rest skeleton with some local rotations set."""
    rot = torch.eye(3).repeat(22, 1, 1)
    for name, R in local.items():
        rot[I(name)] = R
    return forward_kinematics(torch.zeros(3), rot, scaled_offsets(None))[0]


def test_joint_angle_signs_with_fk():
    a = torch.tensor(0.6)
    rest = _pose()
    for side in ("left", "right"):
        hip = _pose(**{f"{side}_hip": hip_flexion(a)})
        assert hip[I(f"{side}_knee"), 2] > rest[I(f"{side}_knee"), 2] + 0.1      # thigh swings forward
        knee = _pose(**{f"{side}_knee": knee_flexion(a)})
        assert knee[I(f"{side}_ankle"), 2] < rest[I(f"{side}_ankle"), 2] - 0.1   # shank swings back
    for side, s in (("left", 1.0), ("right", -1.0)):                             # hanging arm, elbow bent
        down = torch.tensor([0.0, -1.0, 0.0])
        R = left_shoulder(down, torch.tensor(0.0))
        hang = {f"{side}_shoulder": R if s > 0 else mirror(R)}
        straight = _pose(**hang)
        assert straight[I(f"{side}_wrist"), 1] < straight[I(f"{side}_shoulder"), 1] - 0.45   # points down
        bent = _pose(**hang, **{f"{side}_elbow": elbow_flexion(torch.tensor(1.2), s)})
        assert bent[I(f"{side}_wrist"), 2] > straight[I(f"{side}_wrist"), 2] + 0.15         # hand forward
    lean = _pose(spine1=spine_rotation(torch.tensor([0.5, 0.0, 0.0])))
    assert lean[I("neck"), 2] > rest[I("neck"), 2] + 0.1                          # chest leans forward
    look = _pose(head=spine_rotation(torch.tensor([0.0, 0.5, 0.0])), neck=spine_rotation(torch.tensor([0.0, 0.5, 0.0])))
    assert look[I("head"), 0] > rest[I("head"), 0]                                # yaw > 0 turns to +X


def test_leg_ik_reaches_targets_with_knee_forward():
    g = torch.Generator().manual_seed(0)
    off = scaled_offsets(None)
    hip = torch.zeros(200, 3)
    d = torch.randn(200, 3, generator=g) * torch.tensor([0.25, 0.1, 0.25]) + torch.tensor([0.0, -0.6, 0.1])
    ankle = hip + d / d.norm(dim=-1, keepdim=True) * (0.45 + 0.3 * torch.rand(200, 1, generator=g))
    pelvis = axis_rotation("Y", torch.rand(200, generator=g) - 0.5)
    foot = torch.eye(3).expand(200, 3, 3)
    pole = torch.tensor([0.0, 0.0, 1.0]).expand(200, 3)
    R_hip, R_knee, R_ankle = leg_ik(hip, ankle, pole, pelvis, off[I("left_knee")].expand(200, 3),
                                    off[I("left_ankle")].expand(200, 3), foot)
    G_hip = pelvis @ R_hip
    knee = hip + (G_hip @ off[I("left_knee")][:, None])[..., 0]
    got = knee + (G_hip @ R_knee @ off[I("left_ankle")][:, None])[..., 0]
    assert (got - ankle).norm(dim=-1).max() < 1e-4
    mid = 0.5 * (hip + ankle)
    assert ((knee - mid)[:, 2] > -1e-3).all()                                    # knees bend forward
    assert torch.allclose(G_hip @ R_knee @ R_ankle, foot, atol=1e-4)
    flex = torch.atan2(R_knee[:, 2, 1], R_knee[:, 1, 1])
    assert (flex >= 0).all() and (flex <= KNEE_MAX + 1e-5).all()


@pytest.fixture(scope="module")
def batch():
    return generate(192, SyntheticConfig(), torch.Generator().manual_seed(0))


def test_shapes_labels_and_vocabulary(batch):
    motion, labels = batch
    cfg = SyntheticConfig()
    assert motion.root_pos.shape == (192, cfg.frames, 3) and motion.rot.shape == (192, cfg.frames, 22, 3, 3)
    assert motion.contacts.shape == (192, cfg.frames, 4) and motion.scales.shape == (192, 4)
    assert motion.fps == cfg.fps and len(labels) == 192
    used = {name for label in labels for name in label.split("->")}
    assert used == set(ACTIONS)                                                  # every motion type appears
    assert any("->" in label for label in labels) and any("->" not in label for label in labels)
    overall = motion.scales[:, 0] * 1.69
    assert overall.min() >= 1.5 - 1e-4 and overall.max() <= 1.95 + 1e-4
    assert motion.scales[:, 1:].min() >= 0.9 - 1e-6 and motion.scales[:, 1:].max() <= 1.1 + 1e-6
    assert motion.root_pos[..., [0, 2]].mean(1).abs().max() <= cfg.position_range + 1e-4


def test_physically_plausible(batch):
    motion, _ = batch
    m = measure_plausibility(motion)
    assert m["foot_slide"] < 0.02                 # m/s, planted feet stay put
    assert m["foot_slide_p99"] < 0.1
    assert m["penetration"] < 0.01                # no foot through the ground
    assert m["body_penetration"] < 0.01
    assert m["contact_height"] < 0.01             # planted feet are on the ground, not floating
    assert m["max_speed"] < 12.0
    assert m["max_accel"] < 400.0                 # no velocity jumps anywhere, transitions included
    assert m["limit_violations"] < 0.002
    assert 0.8 < m["contact_fraction"] <= 1.0     # some flight (jumps, running), mostly on the ground
    low = motion.fk()[0][:, :, list(SKELETON.contact_joints), 1].amin((1, 2))
    assert (low - SKELETON.sole_height).abs().max() < 0.01                       # ground at y = 0


def test_transitions_are_smooth():
    cfg = SyntheticConfig(transition_prob=1.0)
    motion, labels = generate(48, cfg, torch.Generator().manual_seed(3))
    assert all("->" in label for label in labels)
    pos = motion.fk()[0]
    acc = (pos[:, 2:] - 2 * pos[:, 1:-1] + pos[:, :-2]).norm(dim=-1) * cfg.fps ** 2
    assert acc.max() < 400.0
    jerk_frames = (acc > 150).float().mean()
    assert jerk_frames < 0.01
    m = measure_plausibility(motion)
    assert m["foot_slide"] < 0.02 and m["penetration"] < 0.01


def test_rotations_valid(batch):
    rot = batch[0].rot
    eye = torch.eye(3).expand_as(rot)
    assert (rot.transpose(-1, -2) @ rot - eye).abs().max() < 1e-4
    assert (torch.linalg.det(rot) - 1).abs().max() < 1e-4


def test_deterministic():
    cfg = replace(SyntheticConfig(), frames=32)
    a, la = generate(16, cfg, torch.Generator().manual_seed(5))
    b, lb = generate(16, cfg, torch.Generator().manual_seed(5))
    c, _ = generate(16, cfg, torch.Generator().manual_seed(6))
    assert la == lb and torch.equal(a.rot, b.rot) and torch.equal(a.root_pos, b.root_pos)
    assert torch.equal(a.contacts, b.contacts) and torch.equal(a.scales, b.scales)
    assert not torch.equal(a.root_pos, c.root_pos)


def test_single_action_config_and_errors():
    cfg = SyntheticConfig(actions=(("sit", 1.0),), transition_prob=0.0, frames=90)
    motion, labels = generate(8, cfg, torch.Generator().manual_seed(0))
    assert set(labels) == {"sit"}
    assert motion.root_pos[..., 1].min() < 0.75 * motion.root_pos[..., 1].max()   # somebody sat down
    with pytest.raises(SyntheticError, match="unknown action"):
        generate(2, SyntheticConfig(actions=(("moonwalk", 1.0),)), torch.Generator())
    with pytest.raises(SyntheticError, match="bad config"):
        generate(2, SyntheticConfig(frames=0), torch.Generator())


def test_look_command(tmp_path, capsys):
    from seqprior.synthetic.__main__ import main
    out = tmp_path / "sheet.png"
    main(["--out", str(out), "--n", "2", "--seed", "0", "--frames", "4", "--cell", "64"])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "row 1:" in capsys.readouterr().out


@pytest.mark.parametrize("argv,words", [(["--out", "s.txt"], "must end in .png"), (["--n", "0"], "--n must be"),
                                        (["--actions", "walk,fly"], "unknown action 'fly'")])
def test_look_command_refuses_bad_arguments(argv, words, tmp_path, capsys):
    from seqprior.synthetic.__main__ import main
    full = ["--out", str(tmp_path / "s.png"), *argv]
    with pytest.raises(SystemExit) as e:
        main(full)
    assert e.value.code == 2 and words in capsys.readouterr().err and not list(tmp_path.iterdir())
