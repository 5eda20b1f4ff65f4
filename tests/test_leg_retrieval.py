import math

import torch

from seqprior.leg_retrieval import LEG_JOINTS, UPPER_JOINTS, LegRetrievalConfig, heading_frame, retrieve_legs
from seqprior.rotations import yaw_matrix
from seqprior.skeleton import JOINT_NAMES

FPS = 30.0
LEGS = list(LEG_JOINTS)


def _walker(T: int, period: float | None, turn: float = 0.0, seed: int = 0) -> torch.Tensor:
    """Toy root-relative joints (T, 22, 3), float64: a fixed body whose arms and legs swing with one
    phase (period in frames; None: a slow drift that never comes back), turning by ``turn`` rad per frame."""
    g = torch.Generator().manual_seed(seed)
    base = torch.randn(22, 3, generator=g, dtype=torch.float64) * 0.3
    base[JOINT_NAMES.index("left_hip")] = torch.tensor([0.1, 0.0, 0.0])
    base[JOINT_NAMES.index("right_hip")] = torch.tensor([-0.1, 0.0, 0.0])
    amp = torch.rand(22, 3, generator=g, dtype=torch.float64) * 0.2
    shift = torch.rand(22, 3, generator=g, dtype=torch.float64) * 2 * math.pi
    hips = [JOINT_NAMES.index("left_hip"), JOINT_NAMES.index("right_hip")]
    amp[hips] = 0.0
    t = torch.arange(T, dtype=torch.float64)
    phase = 2 * math.pi * t / period if period else 0.03 * t
    joints = base + amp * torch.sin(phase[:, None, None] + shift)
    return joints @ yaw_matrix(turn * t).mT


def _hidden_legs(T: int, a: int, b: int) -> torch.Tensor:
    seen = torch.ones(T, 22, dtype=torch.float64)
    seen[a:b, LEGS] = 0.0
    return seen


def _leg_error(x, y, a, b):
    return float((x[a:b, LEGS] - y[a:b, LEGS]).norm(dim=-1).mean())


def test_hidden_legs_come_back_from_a_repetition_whatever_the_heading():
    T, a, b = 160, 70, 100
    truth = _walker(T, period=40, turn=0.01)                    # a 1.33 s stride, turning 17 deg/s
    guess = truth.clone()
    guess[a:b, LEGS] += torch.tensor([0.0, 0.0, 0.25], dtype=torch.float64)   # the regressor 25 cm off
    full = LegRetrievalConfig(weight=1.0)
    out = retrieve_legs(guess, _hidden_legs(T, a, b), FPS, full)
    assert _leg_error(guess, truth, a, b) > 0.24
    assert _leg_error(out, truth, a, b) < 0.01
    partway = retrieve_legs(guess, _hidden_legs(T, a, b), FPS, LegRetrievalConfig(weight=0.7))
    assert torch.allclose(partway[a:b, LEGS], guess[a:b, LEGS] + 0.7 * (out - guess)[a:b, LEGS], atol=1e-9)
    assert torch.equal(retrieve_legs(guess, _hidden_legs(T, a, b), FPS), out)     # the default: all the way
    keep = torch.ones(T, 22, dtype=torch.bool)
    keep[a:b, LEGS] = False
    assert torch.equal(out[keep], guess[keep])                  # seen joints and the upper body untouched


def test_no_repetition_keeps_the_answer_and_seen_legs_stay():
    T, a, b = 160, 70, 100
    guess = _walker(T, period=None)
    out = retrieve_legs(guess, _hidden_legs(T, a, b), FPS)
    assert torch.allclose(out, guess, atol=1e-12)
    everything = torch.ones(T, 22, dtype=torch.float64)
    assert torch.equal(retrieve_legs(guess, everything, FPS), guess)


def test_a_joint_partly_seen_moves_by_what_is_unseen_and_chunks_agree():
    T, a, b = 160, 70, 100
    truth = _walker(T, period=40)
    guess = truth.clone()
    guess[a:b, LEGS] += 0.2
    seen = _hidden_legs(T, a, b)
    seen[a:b, LEGS[0]] = 0.4                                   # below the candidates' 0.5: still a query
    out = retrieve_legs(guess, seen, FPS, LegRetrievalConfig(weight=1.0))
    moved = (out[a:b, LEGS[0]] - guess[a:b, LEGS[0]]).norm(dim=-1)
    full = (truth[a:b, LEGS[0]] - guess[a:b, LEGS[0]]).norm(dim=-1)
    assert torch.allclose(moved, 0.6 * full, atol=5e-3)
    assert torch.allclose(retrieve_legs(guess, seen, FPS, LegRetrievalConfig(weight=1.0), chunk=7), out, atol=1e-12)
    seen[85] = 0.0                                             # an empty frame: no upper body to match
    assert torch.equal(retrieve_legs(guess, seen, FPS)[85], guess[85])


def test_matches_must_be_apart_in_time():
    T, a, b = 160, 70, 100
    truth = _walker(T, period=40)
    guess = truth.clone()
    guess[a:b, LEGS] += 0.2
    far = LegRetrievalConfig(min_separation_s=T / FPS)          # nothing is that far: nothing moves
    assert torch.equal(retrieve_legs(guess, _hidden_legs(T, a, b), FPS, far), guess)


def test_heading_frame_puts_the_hips_on_x():
    joints = _walker(50, period=40, turn=0.05)
    jh = joints @ heading_frame(joints).mT
    d = jh[:, JOINT_NAMES.index("left_hip")] - jh[:, JOINT_NAMES.index("right_hip")]
    assert torch.allclose(d[:, 2], torch.zeros(50, dtype=torch.float64), atol=1e-12)
    assert (d[:, 0] > 0).all()
    assert set(LEG_JOINTS).isdisjoint(UPPER_JOINTS)
