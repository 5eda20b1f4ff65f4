"""The refinement's last stage with the skeleton's points from a first-order model of FK.

The refinement starts at the prior's motion and is anchored to it, so its steps are small. Around a
linearisation point every joint and marker moves, to first order, by

    dp_k = d_root + sum_a (w_a x (p_k - pos_a)) + sum_g d_scale_g * chain_g,

over the joints a on the chain from the root to the joint that point k rides on, where w_a is the
world-frame turn of joint a's rotation. That is one product with a constant ancestor matrix per step
instead of FK's chain of 21 rotation products forward and backward, and the turn is itself linear in
the 6D parameters, so the optimiser, its parameters and every loss term stay the exact refinement's
(``fit.fit_all``). The model is rebuilt from the exact FK at the first step and then at growing
intervals (``rebuild_steps``, at most ``FitConfig.relinearise`` steps apart); there its value and
gradient are the exact loss's, and the result is the exact FK of the final parameters.

Layout: joints (or points) first, frames flattened and last (``N = B * T``, person-major), so the
chain sums are one matrix product over all frames and every other product runs along long rows.
Frames: gravity-view world, column vectors (``rotations``).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import torch
from torch import Tensor

from .camera import Camera
from .fit import (FitConfig, JointTargets, _adam, _regularisers, _scale_logits, _scales, joint_target_penalty,
                  reprojection)
from .ground import CONTACT_JOINTS, estimate_ground
from .keypoint_formats import KeypointFormat, marker_positions
from .motion import ROTATIONS, Motion
from .rotations import matrix_to_rot6d, rot6d_to_matrix
from .skeleton import NUM_JOINTS, PARENTS, SKELETON, forward_kinematics, scaled_offsets


@lru_cache(maxsize=None)
def chain_matrix(on: tuple[int, ...]) -> Tensor:
    """(22 + K, 22): C[k, a] = 1 where joint a lies on the chain from the root to point k, that point
    included: the 22 joints first, then markers riding on the joints ``on`` (K,)."""
    C = torch.zeros(NUM_JOINTS, NUM_JOINTS)
    for j in range(NUM_JOINTS):
        k = j
        while k >= 0:
            C[j, k] = 1.0
            k = PARENTS[k]
    return torch.cat([C, C[list(on)]])


def turn_parts(r6: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
    """How a change d of 6D parameters (..., 6) turns their rotation R (``rot6d_to_matrix``'s
    Gram-Schmidt): to first order ``R(r6 + d) = R exp([c]x)`` with c in R's own frame,
    ``c = (t - k s3, -s3, s2)``, ``(s3, s2) = U @ d[:3]``, ``t = v . d[3:]``. Returns U (..., 2, 3),
    v (..., 3), k (...,) and R (..., 3, 3). The 6D's scale and shear do not turn it."""
    a1, a2 = r6[..., :3], r6[..., 3:]
    R = rot6d_to_matrix(r6)
    b1, b2, b3 = R.unbind(-1)
    n1 = a1.square().sum(-1, keepdim=True).sqrt().clamp(min=1e-8)       # (linalg.vector_norm of a length-3
    along = (b1 * a2).sum(-1, keepdim=True)                              # axis is slow on CPU)
    nu = (a2 - along * b1).square().sum(-1, keepdim=True).sqrt().clamp(min=1e-8)
    return torch.stack([b3 / n1, b2 / n1], -2), b3 / nu, (along / nu)[..., 0], R


def _turns(U: Tensor, v: Tensor, k: Tensor, d: Tensor) -> Tensor:
    """c (22, 3, N) of ``turn_parts`` (frames last: U (22, 2, 3, N), v (22, 3, N), k (22, N)) for 6D
    changes d (22, 6, N)."""
    s3, s2 = (U * d[:, None, :3]).sum(2).unbind(1)                                  # (22, N) each
    return torch.stack([(v * d[:, 3:]).sum(1) - k * s3, -s3, s2], 1)


def _skew(v: Tensor) -> Tensor:
    """(..., 3) -> (..., 3, 3) with ``_skew(v) @ x = v x x``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).unflatten(-1, (3, 3))


@dataclass(frozen=True)
class Linearisation:
    """The first-order model at one point, frames last (N = B * T, person-major; P = 22 + K points).
    The point: r6 (22, 6, N), root (3, N), scales (B, 3) free bone scales. turn: (U, v, k) of
    ``turn_parts``; arms (22, 6, 3, N) take a turn to the world turn w and to w x pos; chain (P, 22)
    (``chain_matrix``); points (P, 3, N); lever (P, 3, 3, N) ``-[p]x``; chains (3, P, 3, N) the
    points' derivatives in the torso, arms and legs scales; anchor: ``anchor_parts`` (22, N), (22, 3,
    N); heights: the contact joints' rest heights (B, 4) and their derivatives in the three scales
    (B, 4, 3), exact, as rest heights are linear in the scales (``ground.foot_clearance``)."""
    r6: Tensor
    root: Tensor
    scales: Tensor
    turn: tuple[Tensor, Tensor, Tensor]
    arms: Tensor
    chain: Tensor
    points: Tensor
    lever: Tensor
    chains: Tensor
    anchor: tuple[Tensor, Tensor]
    heights: tuple[Tensor, Tensor]


def anchor_parts(R: Tensor, residual: Tensor) -> tuple[Tensor, Tensor]:
    """The anchor's squared 6D residual under a small turn c of its rotation: the columns move by
    ``R (c x e1)`` and ``R (c x e2)``, so with f the residual in R's frame the square is
    ``|f|^2 + 2 g.c + |c|^2 + c_3^2``, ``g = (f_6, -f_3, f_2 - f_4)``. R (..., 3, 3), residual (..., 6)
    -> |f|^2 (...,) and g (..., 3)."""
    Rt = R.transpose(-1, -2)
    f = torch.cat([(Rt @ residual[..., :3, None])[..., 0], (Rt @ residual[..., 3:, None])[..., 0]], -1)
    return f.square().sum(-1), torch.stack([f[..., 5], -f[..., 2], f[..., 1] - f[..., 3]], -1)


def scale_parts(C: Tensor, glob: Tensor, scales: Tensor) -> tuple[Tensor, Tensor]:
    """Points are linear in the bone offsets (``G_parent @ offset`` per bone), so in the torso, arms and
    legs scales. C (P, 22) ``chain_matrix``, glob (22, N, 3, 3) global rotations, scales (B, 4) ->
    the points' derivatives (3, P, 3, N) and the contact joints' rest-pose ones (B, 4, 3)."""
    J, N = glob.shape[:2]
    overall = scales[:, :1].repeat_interleave(N // scales.shape[0], 0)             # (N, 1)
    base = scaled_offsets(None, dtype=glob.dtype, device=glob.device)               # (22, 3)
    parent = torch.cat([torch.eye(3).to(glob).expand(1, N, 3, 3), glob[list(PARENTS[1:])]])
    bones = (parent @ (base[:, None] * overall[None, :, :])[..., None])[..., 0]      # (22, N, 3)
    in_group = torch.stack([C * (torch.tensor(SKELETON.joint_group) == g).to(C) for g in (1, 2, 3)])  # (3, P, 22)
    chains = (in_group @ bones.permute(0, 2, 1).reshape(J, 3 * N)).reshape(3, -1, 3, N)
    rest = (in_group[:, CONTACT_JOINTS] @ base[:, 1]).T * scales[:, :1, None]       # (B, 4, 3)
    return chains, rest


def linearise(r6: Tensor, root: Tensor, scales: Tensor, target: Tensor, fmt: KeypointFormat) -> Linearisation:
    """The model at r6 (22, 6, N), root (3, N), scales (B, 4) of B persons (N = B * T), for the anchor's
    target (22, 6, N)."""
    N, B = root.shape[1], scales.shape[0]
    U, v, k, local = turn_parts(r6.transpose(1, 2).contiguous())                   # (22, N, ...) each
    per_frame = scales.repeat_interleave(N // B, 0)                                 # (N, 4)
    pos, glob = forward_kinematics(root.T, local.transpose(0, 1), scaled_offsets(per_frame))  # (N, 22, 3), (..., 3, 3)
    points = torch.cat([pos, marker_positions(pos, glob, fmt, per_frame[:, 0])], 1)   # (N, P, 3)
    G = glob.transpose(0, 1)                                                        # (22, N, 3, 3)
    arms = torch.cat([G, _skew(-pos.transpose(0, 1)) @ G], -2)                     # (22, N, 6, 3): w, w x pos
    C = chain_matrix(tuple(fmt.joints)).to(r6)                                      # (P, 22)
    chains, rest = scale_parts(C, G, scales)
    f_sq, f_turn = anchor_parts(local, matrix_to_rot6d(local) - target.transpose(1, 2))  # (22, N), (22, N, 3)
    frames_last = lambda x: x.movedim(1, -1).contiguous()  # noqa: E731  (22, N, ..) -> (22, .., N)
    return Linearisation(r6.clone(), root.clone(), scales[:, 1:].clone(), (frames_last(U), frames_last(v), k),
                         frames_last(arms), C, points.permute(1, 2, 0).contiguous(),
                         _skew(-points).permute(1, 2, 3, 0).contiguous(), chains, (f_sq, frames_last(f_turn)),
                         ((rest * scales[:, None, 1:]).sum(-1), rest))


def model_points(lin: Linearisation, r6: Tensor, root: Tensor, scales: Tensor) -> tuple[Tensor, Tensor]:
    """Points (P, 3, N) and squared anchor residuals (22, N) of the model ``lin`` at r6 (22, 6, N), root
    (3, N) and scales (B, 4)."""
    J, _, N = r6.shape
    c = _turns(*lin.turn, r6 - lin.r6)                                               # (22, 3, N)
    y = (lin.arms * c[:, None]).sum(2)                                              # (22, 6, N): w, w x pos
    sums = (lin.chain @ y.reshape(J, 6 * N)).reshape(-1, 6, N)                      # (P, 6, N) over each chain
    ds = (scales[:, 1:] - lin.scales).T.repeat_interleave(N // scales.shape[0], 1)  # (3, N)
    moved = ((lin.lever * sums[:, None, :3]).sum(2) - sums[:, 3:]                   # sum_a w_a x (p - pos_a)
             + (lin.chains * ds[:, None, None]).sum(0))
    f_sq, g = lin.anchor
    return lin.points + moved + (root - lin.root)[None], f_sq + ((2 * g + c) * c).sum(1) + c[:, 2].square()


def model_clearance(lin: Linearisation, scales: Tensor) -> Tensor:
    """The feet's clearance (B, 4) (``ground.foot_clearance``) at scales (B, 4), from ``lin``."""
    heights, slope = lin.heights
    y = heights + (slope * (scales[:, None, 1:] - lin.scales[:, None])).sum(-1)
    return y - y.amin(-1, keepdim=True) + SKELETON.sole_height


def rebuild_steps(iterations: int, longest: int) -> list[int]:
    """The steps at which the model is rebuilt: the first, then after intervals of half the steps taken
    so far, at least 1 and at most ``longest`` (Adam's first steps move the most)."""
    steps = [0]
    while True:
        nxt = steps[-1] + min(longest, max(1, steps[-1] // 2))
        if nxt >= iterations:
            return steps
        steps.append(nxt)


def fit_all_linearised(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig, fps: float, start: Motion,
                       anchor: Motion | None, anchor_weight: float | Tensor, targets: JointTargets | None,
                       sigma_px: Tensor) -> Motion:
    """``fit.fit_all`` (the same parameters, terms and steps) with the points of the first-order model,
    rebuilt at ``rebuild_steps(cfg.iterations[1], cfg.relinearise)``. kp (B, T, K, 3); ``anchor``
    (gravity-view, at kp's frames; None: none) and its weight (a number or (B, T, 22))."""
    B, T = start.batch, start.frames
    N = B * T
    # (B, T, 22, F) -> (22, F, N)
    joints_first = lambda x: x.reshape(N, NUM_JOINTS, -1).permute(1, 2, 0).contiguous()  # noqa: E731
    root = start.root_pos.reshape(N, 3).T.contiguous().requires_grad_(True)
    r6 = joints_first(matrix_to_rot6d(start.rot)).requires_grad_(True)
    logits = _scale_logits(start.scales).requires_grad_(True)
    ground = estimate_ground(start.fk()[0], None, start.scales).requires_grad_(True)
    overall = start.scales[:, :1]
    norm = kp[..., 2].sum().clamp(min=1.0)
    if anchor is None:
        anchor, anchor_weight = start, 0.0
    target = joints_first(anchor.features()[..., ROTATIONS])                        # (22, 6, N)
    aw = joints_first(torch.as_tensor(anchor_weight, dtype=kp.dtype).expand(B, T, NUM_JOINTS)[..., None])[:, 0]
    pose_terms = cfg.w_rot_smooth or cfg.w_pose or cfg.w_limits or cfg.w_upright
    rebuild, state = set(rebuild_steps(cfg.iterations[1], cfg.relinearise)), {"step": 0}

    def loss() -> Tensor:
        scales = _scales(logits, overall)
        if state["step"] in rebuild:
            with torch.no_grad():
                state["model"] = linearise(r6, root, scales, target, fmt)
        state["step"] += 1
        lin = state["model"]
        points, anchor_sq = model_points(lin, r6, root, scales)
        points = points.permute(2, 0, 1).reshape(B, T, -1, 3)
        pos = points[:, :, :NUM_JOINTS]
        # the pose terms need the exact rotations (the refinement leaves them out)
        r6_bt = r6.permute(2, 0, 1).reshape(B, T, NUM_JOINTS, 6) if pose_terms else None
        local = rot6d_to_matrix(r6_bt) if pose_terms else None
        total = (reprojection(points[:, :, NUM_JOINTS:], kp, cam, sigma_px).sum() / norm
                 + _regularisers(cfg, pos, local, r6_bt, scales, ground, fps, model_clearance(lin, scales))
                 + (aw * anchor_sq).sum(0).mean())
        return total if targets is None else total + targets.scale * joint_target_penalty(pos, targets)

    _adam([root, r6, logits, ground], cfg.lr[1], cfg.iterations[1], loss)
    with torch.no_grad():
        rot = rot6d_to_matrix(r6.permute(2, 0, 1)).reshape(B, T, NUM_JOINTS, 3, 3)
        return Motion(root.detach().T.reshape(B, T, 3), rot, start.contacts, _scales(logits, overall).detach(),
                      start.fps)
