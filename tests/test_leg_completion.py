"""The leg-completion network: features invariant to where the body stands and faces, training batches
and resume, a tiny overfit, completion touching only long-unseen legs, the checkpoint entry, the CLI."""
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from seqprior.checkpoint import attach_component, load_checkpoint
from seqprior.leg_completion import (FEATURES, LEG_JOINTS, PELVIS, LegCompleter, LegCompletionApply, LegCompletionConfig,
                                     LegTrainConfig, completed_legs, completion_features, completion_loss, member_legs,
                                     train_leg_completer, training_batch)
from seqprior.prior import Prior
from seqprior.reconstruct import ReconstructConfig, complete_unseen_legs
from seqprior.rotations import yaw_matrix
from seqprior.synthetic.compose import SyntheticConfig, generate
from train import legs_cli

LEGS = list(LEG_JOINTS)
TINY = LegCompletionConfig(width=16, dilations=(1, 2), dropout=0.0, members=2)
CMU = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cmu"


@pytest.fixture(scope="module")
def walks():
    """Synthetic motions: their world joints (T, 22, 3) and the motions themselves."""
    motion, _ = generate(3, replace(SyntheticConfig(), frames=180), torch.Generator().manual_seed(0))
    return [motion.fk()[0][b].float() for b in range(3)], motion


def _tiny_train(steps=3, **kw):
    return LegTrainConfig(steps=steps, batch_size=4, window=(24, 40), warmup=1, ckpt_every=1, **kw)


def _untrained_net(agree: bool = False) -> LegCompleter:
    """A TINY network whose answer is far from any pose; ``agree``: its members identical."""
    net = LegCompleter(TINY).eval()
    for m in net.members:
        torch.nn.init.normal_(m.out.weight, std=0.1)
    if agree:
        net.members[1].load_state_dict(net.members[0].state_dict())
    return net


def test_features_do_not_depend_on_where_the_body_stands_or_faces():
    g = torch.Generator().manual_seed(0)
    joints = torch.randn(2, 30, 22, 3, generator=g, dtype=torch.float64).cumsum(1) * 0.05
    known = torch.rand(2, 30, 6, generator=g) > 0.3
    x, _ = completion_features(joints, known, 30.0)
    assert x.shape == (2, 30, FEATURES) and torch.isfinite(x).all()
    moved = joints @ yaw_matrix(torch.tensor(1.1, dtype=torch.float64)).mT + torch.tensor([3.0, 0.0, -2.0],
                                                                                          dtype=torch.float64)
    y, _ = completion_features(moved, known, 30.0)
    assert torch.allclose(x, y, atol=1e-10)
    legs = x[..., 42:60].unflatten(-1, (6, 3))                         # the seen legs, zero where unseen
    assert (legs[~known] == 0).all() and torch.equal(x[..., 60:], known.to(x.dtype))


def test_training_batches_hide_a_span_and_repeat_for_a_seed(walks):
    seqs, _ = walks
    tc = _tiny_train()
    a = training_batch(seqs, tc, torch.Generator().manual_seed(1))
    b = training_batch(seqs, tc, torch.Generator().manual_seed(1))
    x, legs, known = a
    B, W = known.shape[:2]
    assert B == 4 and 24 <= W <= 40 and x.shape == (B, W, FEATURES) and legs.shape == (B, W, 6, 3)
    assert (~known).any(1).any(-1).all()                               # every window hides some leg
    assert all(torch.equal(p, q) for p, q in zip(a, b))


def test_tiny_overfit_reduces_loss(walks):
    seqs, _ = walks
    x, legs, known = training_batch(seqs, _tiny_train(), torch.Generator().manual_seed(0))
    torch.manual_seed(0)
    net = LegCompleter(TINY)
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    losses = []
    for _ in range(80):
        loss = sum(completion_loss(pred, legs, known, 0.1) for pred in net(x))     # each member on its own
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert sum(losses[-5:]) < 0.5 * sum(losses[:5])


def test_completion_moves_only_long_unseen_legs_where_the_upper_body_is_seen(walks):
    seqs, _ = walks
    torch.manual_seed(0)
    net = _untrained_net()
    joints = seqs[0]
    T = joints.shape[0]
    seen = torch.ones(T, 22)
    seen[20:60, LEGS] = 0.0                    # long run: moved
    seen[100:104, LEGS] = 0.0                  # 4 frames: too short
    seen[70:90, LEGS + [PELVIS]] = 0.0         # the hips' keypoints too: its input stands on them
    seen[130:170, :] = 0.0                     # nothing seen: left to the rest of the pipeline
    out = completed_legs(net, joints, seen, 30.0, LegCompletionApply(weight=1.0, window=64))
    changed = (out - joints).norm(dim=-1) > 1e-7                       # (T, 22)
    assert changed[20:60][:, LEGS].all() and changed.sum() == 40 * 6 and not changed[70:90].any()
    half = completed_legs(net, joints, seen, 30.0, LegCompletionApply(weight=0.5, window=64))
    assert torch.allclose(half, 0.5 * (joints + out), atol=1e-6)
    assert torch.equal(completed_legs(net, joints, torch.ones(T, 22), 30.0), joints)


def test_members_that_disagree_move_the_legs_less(walks):
    seqs, _ = walks
    joints = seqs[0]
    T = joints.shape[0]
    seen = torch.ones(T, 22)
    seen[20:80, LEGS] = 0.0
    cfg = LegCompletionApply(weight=0.6, spread=0.05, window=64)
    agree = _untrained_net(agree=True)
    mean, spread = member_legs(agree, joints, seen[:, LEGS] > 0.5, 30.0, 64)
    assert spread.abs().max() < 1e-6
    goal = joints[:, :1] + mean
    out = completed_legs(agree, joints, seen, 30.0, cfg)            # they agree: the whole weight
    assert torch.allclose(out[20:80, LEGS], joints[20:80, LEGS] + 0.6 * (goal - joints[:, LEGS])[20:80], atol=1e-6)
    torch.manual_seed(1)
    apart = _untrained_net()
    mean, spread = member_legs(apart, joints, seen[:, LEGS] > 0.5, 30.0, 64)
    assert spread[20:80].min() > 0.01
    moved = (completed_legs(apart, joints, seen, 30.0, cfg) - joints)[20:80, LEGS].norm(dim=-1)
    full = (joints[:, :1] + mean - joints[:, LEGS])[20:80].norm(dim=-1)
    w = 0.6 / (1 + (spread[20:80] / 0.05).square())
    assert torch.allclose(moved, w * full, atol=1e-5) and (moved < 0.6 * full - 1e-4).all()


def test_reconstruction_stage_keeps_the_other_joints_and_the_bones(walks):
    _, motion = walks
    torch.manual_seed(0)
    net = _untrained_net()
    seen = torch.ones(motion.batch, motion.frames, 22)
    seen[:, 40:100, LEGS] = 0.0
    out = complete_unseen_legs(motion, net, seen, ReconstructConfig())
    a, b = motion.fk()[0], out.fk()[0]
    others = [j for j in range(22) if j not in LEGS]
    assert torch.allclose(a[..., others, :], b[..., others, :], atol=1e-5)
    assert (b[:, 40:100, LEGS] - a[:, 40:100, LEGS]).norm(dim=-1).mean() > 0.01
    assert torch.equal(out.root_pos, motion.root_pos) and torch.equal(out.scales, motion.scales)
    off = complete_unseen_legs(motion, net, torch.ones_like(seen), ReconstructConfig())
    assert off is motion


def test_resume_matches_uninterrupted_and_the_entry_loads_with_the_prior(walks, tmp_path, tiny_checkpoint):
    seqs, _ = walks
    quiet = dict(log=lambda *a: None)
    full = train_leg_completer(seqs, tmp_path / "full", _tiny_train(4), TINY, **quiet)
    train_leg_completer(seqs, tmp_path / "killed", _tiny_train(4), TINY, stop_at=2, **quiet)
    assert load_checkpoint(tmp_path / "killed" / "last.pt")["step"] == 2
    resumed = train_leg_completer(seqs, tmp_path / "killed", _tiny_train(4), TINY, resume=True, **quiet)
    assert load_checkpoint(tmp_path / "killed" / "last.pt")["step"] == 4
    for p, q in zip(full.state_dict().values(), resumed.state_dict().values()):
        assert torch.allclose(p, q, atol=1e-6)
    stored = (tmp_path / "killed" / "config.json").read_text()
    with pytest.raises(ValueError, match="different leg-completion config"):
        train_leg_completer(seqs, tmp_path / "killed", replace(_tiny_train(4), lr=0.5), TINY, resume=True, **quiet)
    assert (tmp_path / "killed" / "config.json").read_text() == stored            # the run's own config kept
    attach_component(tiny_checkpoint, tmp_path / "full" / "last.pt", "legs", tmp_path / "both.pt")
    prior = Prior.load(tmp_path / "both.pt")
    assert prior.legs is not None and Prior.load(tiny_checkpoint).legs is None
    for p, q in zip(prior.legs.state_dict().values(), full.state_dict().values()):
        assert torch.allclose(p, q, atol=1e-2, rtol=1e-2)              # fp16 storage


@pytest.mark.parametrize("argv,words", [(["--bvh", "no/such/dir"], "not a folder"),
                                        (["--steps", "0"], "--steps must be at least 1"),
                                        (["--attach", "no/such.pt"], "not found")])
def test_cli_bad_input_exits_2_with_one_line(argv, words, tmp_path, capsys):
    args = {"--bvh": str(tmp_path), "--out": str(tmp_path / "run")}
    for k, v in zip(argv[::2], argv[1::2]):
        args[k] = v
    assert legs_cli.main([a for kv in args.items() for a in kv]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("seqprior-train-legs:") and words in err[0], err
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(not (CMU / "05_01.bvh").exists(), reason="CMU clips not available")
def test_cli_trains_on_bvh_and_attaches(tmp_path, tiny_checkpoint):
    (tmp_path / "bvh").mkdir()
    (tmp_path / "bvh" / "05_01.bvh").symlink_to(CMU / "05_01.bvh")
    prior_copy = tmp_path / "prior.pt"
    prior_copy.write_bytes(tiny_checkpoint.read_bytes())
    argv = ["--bvh", str(tmp_path / "bvh"), "--out", str(tmp_path / "run"), "--steps", "1", "--holdout", "",
            "--attach", str(prior_copy)]
    assert legs_cli.main(argv) == 0
    assert Prior.load(prior_copy).legs is not None
    assert legs_cli.main([*argv[:-2], "--holdout", "05_01"]) == 2            # nothing left to train on
