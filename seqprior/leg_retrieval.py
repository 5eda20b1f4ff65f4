"""Hidden legs taken from the clip's own repetitions (within-clip retrieval).

Real motion repeats: a walk's strides, a run's, a dance's figures. Where a track's legs are unseen, a
frame whose upper body (and its motion) matches one where the legs are seen, a second or more away,
most likely has that frame's legs too: the arms' swing and the hips' sway give the legs' phase. So
for each frame with a leg joint unseen, the ``k`` visible frames whose upper-body features are
nearest (root-relative joints and their velocities, in the hips' heading frame, so that a turn does
not matter) give their legs, weighted by a softmax of the distance, and the unseen joints move
towards them as far as the best match is close: ``weight`` (all) of the way below ``gate[0]``, not
at all above ``gate[1]``. A clip without repetitions finds no close match and keeps the regressor's answer.
Legs hidden for the middle 40 %, the whole pipeline (docs/rounds.md, 2026-12-25): hidden joints of
nine 4 s segments of the held-out CMU clips 101.4 -> 96.5 mm, of twenty-one 2 s ones 89.4 -> 88.9, of
the benchmark's 4 s cases held-out 99.8 -> 99.4 and trained-on 75.1 -> 64.9. Where nothing repeats
a match of the upper body alone can mislead: the benchmark's 09_12 case at the lifter 102.7 -> 109.9
(with a 0.03 m gate 110.8, and matches 0.27 s away allowed too 120.6).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .observations import JOINT_GROUPS
from .rotations import yaw_matrix
from .skeleton import JOINT_NAMES

_N = JOINT_NAMES.index
LEG_JOINTS = tuple(_N(n) for n in JOINT_GROUPS["legs"])
UPPER_JOINTS = tuple(_N(n) for n in ("left_hip", "right_hip", "spine1", "spine2", "spine3", "neck", "head",
                                     "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
                                     "left_wrist", "right_wrist"))


@dataclass(frozen=True)
class LegRetrievalConfig:
    neighbours: int = 4                       # visible frames whose legs are averaged
    temperature_m: float = 0.05               # softmax temperature of the feature distance, metres
    gate_m: tuple[float, float] = (0.01, 0.02)   # best-match distance: full weight below, none above
    weight: float = 1.0                       # the most the unseen joints move towards the match (0.7:
                                              # the benchmark's held-out cases over three draws 93.8
                                              # against 93.9, trained-on 66.3 against 64.5, 4 s segments
                                              # 96.7 against 96.5; walk_legs_hidden 58.7 against 60.3)
    min_separation_s: float = 1.0             # a match at least this far in time (a repetition, not the
                                              # span's own neighbourhood, whose upper body is alike
                                              # while the legs move on; at the lifter, the benchmark's
                                              # 09_12 case with a 0.03 m gate: 0.27 s 120.6 mm, 1 s
                                              # 110.8, no retrieval 102.7)
    velocity_lag_s: float = 0.1               # the features' velocities: differences over +- this


def heading_frame(joints: Tensor) -> Tensor:
    """Per-frame rotations about +Y that turn the hips' left-right axis onto +x.
    joints (T, 22, 3) root-relative -> (T, 3, 3); the joints in that frame are ``joints @ R.mT``."""
    d = joints[:, _N("left_hip")] - joints[:, _N("right_hip")]                  # (T, 3)
    return yaw_matrix(-torch.atan2(-d[:, 2], d[:, 0]))


def upper_body_features(joints_h: Tensor, lag: int) -> Tensor:
    """Heading-frame joints (T, 22, 3) -> (T, F) upper-body positions and their velocities over +-lag."""
    T = joints_h.shape[0]
    up = joints_h[:, list(UPPER_JOINTS)]                                           # (T, U, 3)
    t = torch.arange(T, device=joints_h.device)
    vel = up[(t + lag).clamp(max=T - 1)] - up[(t - lag).clamp(min=0)]
    return torch.cat([up.reshape(T, -1), vel.reshape(T, -1)], -1)


def retrieve_legs(joints: Tensor, seen: Tensor, fps: float, cfg: LegRetrievalConfig = LegRetrievalConfig(),
                  chunk: int = 1024) -> Tensor:
    """One track's root-relative joints (T, 22, 3) with the unseen leg joints moved towards the legs of
    its matching visible frames; ``seen`` (T, 22) in [0, 1] (1: the joint's keypoints seen; an unseen
    joint moves by (1 - seen) of the gated weight). Only frames with most of the upper body seen take
    part; of those, the ones whose legs are all seen are the candidates; nothing changes without
    ``neighbours`` of them. Memory O(chunk x T)."""
    legs = list(LEG_JOINTS)
    legs_seen = (seen[:, legs] > 0.5).all(-1)                                      # (T,)
    upper_seen = seen[:, list(UPPER_JOINTS)].mean(-1) > 0.5      # the match needs the upper body seen
    cand = torch.nonzero(legs_seen & upper_seen).flatten()
    hid = torch.nonzero(~legs_seen & upper_seen).flatten()
    if len(cand) < cfg.neighbours or len(hid) == 0:
        return joints
    R = heading_frame(joints)                                                      # (T, 3, 3)
    jh = joints @ R.mT                                                             # (T, 22, 3)
    feats = upper_body_features(jh, max(1, round(cfg.velocity_lag_s * fps)))
    legs_h = jh[:, legs]                                                           # (T, 6, 3) heading frame
    leg_ids = torch.tensor(legs, device=joints.device)
    scale = feats.shape[1] ** -0.5                                                 # RMS over the features
    apart = round(cfg.min_separation_s * fps)
    out = joints.clone()                                   # only the moved joints leave the heading frame
    for h in torch.split(hid, chunk):
        d = torch.cdist(feats[h], feats[cand]) * scale                            # (H, C) metres
        d = d.masked_fill((h[:, None] - cand[None]).abs() < apart, float("inf"))
        dk, ik = d.topk(cfg.neighbours, largest=False)                             # (H, k)
        ok = torch.isfinite(dk[:, 0])
        w = torch.softmax(-dk.nan_to_num(posinf=1e9) / cfg.temperature_m, -1)    # (H, k)
        found = (w[..., None, None] * legs_h[cand[ik]]).sum(1)                     # (H, 6, 3)
        lo, hi = cfg.gate_m
        gate = cfg.weight * ((hi - dk[:, 0]) / (hi - lo)).clamp(0, 1) * ok         # (H,)
        a = (gate[:, None] * (1 - seen[h][:, legs].clamp(0, 1)))[..., None]        # (H, 6, 1)
        own = legs_h[h]                                                            # (H, 6, 3)
        moved = own + a * (found - own)
        out[h[:, None], leg_ids[None]] = moved @ R[h]
    return out
