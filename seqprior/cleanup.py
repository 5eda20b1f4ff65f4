"""Post-processing of generated motion: seams where generated frames meet known ones, and feet on the
ground without sliding.

Both are small, closed-form corrections applied after sampling, so the prior's pose stays as it
was: ``close_seams`` spreads the offset between a generated run and its known neighbours across the
run (positions linearly, rotations through their axis-angle log), ``lock_feet`` solves one linear
least-squares problem for a smooth root-translation correction that plants the contact feet.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .ground import CONTACT_JOINTS, foot_clearance
from .motion import Motion
from .rotations import axis_angle_to_matrix, matrix_to_axis_angle, rotation_between
from .skeleton import JOINT_NAMES, PARENTS
from .unseen_spans import run_lengths, run_starts
from .windows import window_starts

# per leg: hip, knee, ankle joint indices and the two contact channels (ankle, foot) of the leg
LEGS = tuple((tuple(JOINT_NAMES.index(f"{side}_{j}") for j in ("hip", "knee", "ankle")), (2 * i, 2 * i + 1))
             for i, side in enumerate(("left", "right")))


def unknown_runs(known: Tensor) -> list[tuple[int, int]]:
    """Maximal runs [a, b) of False in a (T,) bool mask, in order."""
    unknown = ~known.bool()
    lengths = run_lengths(unknown)
    return [(a, a + int(lengths[a])) for a in torch.nonzero(run_starts(unknown)).flatten().tolist()]


def _run_weights(a: int, b: int, T: int, dtype) -> tuple[Tensor, Tensor]:
    """Blend weights over the run [a, b) for its left and right offsets (T-independent shapes (b-a,)).
    Both neighbours known: a linear cross-fade; one: that offset over the whole run; none: zero."""
    n = b - a
    left, right = a > 0, b < T
    s = torch.linspace(0, 1, n, dtype=dtype) if n > 1 else torch.full((1,), 0.5, dtype=dtype)
    if left and right:
        return 1 - s, s
    return torch.full((n,), float(left), dtype=dtype), torch.full((n,), float(right), dtype=dtype)


def _extrapolate(x: Tensor, known: Tensor, t: int, step: int) -> Tensor:
    """Continue known x (T, ...) from frame t one frame in direction ``step`` (-1 or +1) with its
    last known velocity (constant position if the frame before t is not known)."""
    u = t - step
    if 0 <= u < len(known) and known[u]:
        return 2 * x[t] - x[u]
    return x[t]


def close_seams(gen: Motion, known_motion: Motion, known: Tensor) -> Motion:
    """Make generated frames join the known ones without a jump.

    gen, known_motion: batches of the same shape (B, T); known: (B, T, J) bool, True where joint j's
    rotation is known (joint 0 also carries the root position). Per joint and unknown run, the offset
    between the known neighbour (extrapolated one frame) and the generated boundary frame is spread
    over the run. Known frames are taken from ``known_motion``. Returns a new Motion."""
    B, T, J = known.shape
    pos, rot = gen.root_pos.clone(), gen.rot.clone()
    for b in range(B):
        for j in range(J):
            k = known[b, :, j]
            kr, gr = known_motion.rot[b, :, j], gen.rot[b, :, j]                 # (T, 3, 3)
            for a, e in unknown_runs(k):
                wl, wr = _run_weights(a, e, T, pos.dtype)
                log = torch.zeros(e - a, 3, dtype=pos.dtype)
                if a > 0:
                    log = log + wl[:, None] * matrix_to_axis_angle(_rot_extrapolate(kr, k, a - 1, 1) @ gr[a].T)
                if e < T:
                    log = log + wr[:, None] * matrix_to_axis_angle(_rot_extrapolate(kr, k, e, -1) @ gr[e - 1].T)
                rot[b, a:e, j] = axis_angle_to_matrix(log) @ gr[a:e]
                if j == 0:
                    kp, gp = known_motion.root_pos[b], gen.root_pos[b]
                    off_l = _extrapolate(kp, k, a - 1, 1) - gp[a] if a > 0 else torch.zeros(3, dtype=pos.dtype)
                    off_r = _extrapolate(kp, k, e, -1) - gp[e - 1] if e < T else torch.zeros(3, dtype=pos.dtype)
                    pos[b, a:e] = gp[a:e] + wl[:, None] * off_l + wr[:, None] * off_r
    return replace(gen, root_pos=pos, rot=rot)


def _rot_extrapolate(R: Tensor, known: Tensor, t: int, step: int) -> Tensor:
    """Rotation version of ``_extrapolate``: R (T, 3, 3), applying the last known frame-to-frame turn."""
    u = t - step
    if 0 <= u < len(known) and known[u]:
        return R[t] @ R[u].T @ R[t]
    return R[t]


@dataclass(frozen=True)
class FootLockConfig:
    slide: float = 10.0         # contact foot moves between two contact frames (m / frame)
    height: float = 1.0         # contact foot at its standing height above the ground
    smooth: float = 20.0        # second difference of the correction (keeps it a gentle drift)
    size: float = 1e-3          # the correction itself (keeps it small where nothing constrains it)
    low: float = 0.05           # a foot this close to its standing height counts as a contact too
    passes: int = 3             # active-set passes that lift feet out of the ground
    min_run: int = 3            # frames: shorter contacts are not planted
    blend: int = 4              # frames over which a planted ankle eases in and out
    segment: int = 480          # frames solved together by ``lock_feet``
    max_pin: float = 0.3       # m: the furthest a planted ankle is moved from where it was generated
    fade: int = 10              # frames over which leg corrections fade in next to frames kept as they are


def _diff(T: int, order: int, dtype) -> Tensor:
    """(T - order, T) finite-difference matrix."""
    D = torch.eye(T, dtype=dtype)
    for _ in range(order):
        D = D[1:] - D[:-1]
    return D


def _lock_delta(feet: Tensor, clear: Tensor, contact: Tensor, free: Tensor, cfg: FootLockConfig,
                fixed: Tensor | None = None) -> Tensor:
    """The least-squares root correction of ``lock_feet`` for one stretch. feet (B, T, 4, 3) float64,
    clear (B, 1, 4), contact (B, T, 4) bool, free (B, T) bool, fixed (B, T, 3) the values of the
    frames that are not free (default 0) -> delta (B, T, 3)."""
    B, T = free.shape
    dt = feet.dtype
    fixed = torch.zeros(B, T, 3, dtype=dt) if fixed is None else fixed.to(dt)
    D1, D2 = _diff(T, 1, dt), _diff(T, 2, dt)
    base = cfg.smooth * D2.T @ D2 + cfg.size * torch.eye(T, dtype=dt)            # (T, T)
    pinned = torch.diag_embed((~free).to(dt)) * 1e6                              # (B, T, T)
    stay = (contact[:, 1:] & contact[:, :-1]).to(dt)                             # (B, T-1, 4)
    vel = feet[:, 1:] - feet[:, :-1]                                             # (B, T-1, 4, 3)
    H = base + pinned + D1.T @ (cfg.slide * stay.sum(-1)[..., None] * D1)        # (B, T, T)
    g = -(D1.T @ (cfg.slide * stay[..., None] * vel).sum(2)) + 1e6 * (~free)[..., None] * fixed  # (B, T, 3)
    delta = torch.linalg.solve(H, g)                                              # x, z; y refined below
    sole = feet[..., 1] - clear                                                   # (B, T, 4) height over ground
    w_h = cfg.height * contact.to(dt)
    for _ in range(cfg.passes):
        under = (sole + delta[..., 1:2] < 0) & ~contact                           # lift these feet to 0
        w = w_h + cfg.height * under.to(dt)
        gy = g[..., 1] - (w * sole).sum(-1)
        delta[..., 1] = torch.linalg.solve(H + torch.diag_embed(w.sum(-1)), gy[..., None])[..., 0]
    return torch.where(free[..., None], delta, fixed)


def lock_feet(motion: Motion, free: Tensor | None = None, cfg: FootLockConfig = FootLockConfig()) -> Motion:
    """Plant contact feet of a world-frame motion (ground y = 0) by a smooth root-translation
    correction delta (B, T, 3) from one least-squares solve per axis: contact feet do not move between
    contact frames and stand at their height, no foot goes below the ground. Contacts: the motion's
    own contact channel, or a foot within ``cfg.low`` of its standing height. free: (B, T) bool, frames
    that may change (default all); elsewhere delta = 0. Long motions are solved in stretches of
    ``cfg.segment`` frames one after another (the solve is dense in the frames), each holding the
    frames it shares with the last at their solved values. Returns a new Motion."""
    B, T = motion.root_pos.shape[:2]
    feet = motion.fk()[0][:, :, CONTACT_JOINTS].detach().to(torch.float64)       # (B, T, 4, 3)
    clear = foot_clearance(motion.scales).to(feet).reshape(B, 1, 4)
    contact = (motion.contacts.to(feet) > 0.5) | (feet[..., 1] - clear < cfg.low)   # (B, T, 4)
    free = torch.ones(B, T, dtype=torch.bool) if free is None else free.bool()
    delta = torch.zeros(B, T, 3, dtype=feet.dtype)
    done = torch.zeros(B, T, dtype=torch.bool)
    for s in window_starts(T, cfg.segment, cfg.segment * 3 // 4):
        sl = slice(s, s + cfg.segment)
        d = _lock_delta(feet[:, sl], clear, contact[:, sl], free[:, sl] & ~done[:, sl], cfg, delta[:, sl])
        delta[:, sl], done[:, sl] = d, True
    return replace(motion, root_pos=motion.root_pos + delta.to(motion.root_pos))


def two_bone_ik(hip: Tensor, knee: Tensor, ankle: Tensor, target: Tensor, hinge: Tensor) -> tuple[Tensor, Tensor]:
    """World rotations that move a hip-knee-ankle chain's ankle onto ``target`` (as close as the
    bone lengths allow): a knee bend about the chain's plane normal, then a swing about the hip.
    hip, knee, ankle, target (..., 3); hinge (..., 3) the knee axis used when the leg is straight.
    Returns (R_hip, R_knee) (..., 3, 3): new hip global = R_hip @ old, knee global = R_hip @ R_knee @ old."""
    u, v = knee - hip, ankle - knee
    l1, l2 = u.norm(dim=-1), v.norm(dim=-1)
    n = torch.cross(u, v, dim=-1)
    n = torch.where(n.norm(dim=-1, keepdim=True) > 1e-6, n, hinge)
    n = torch.nn.functional.normalize(n, dim=-1)
    interior = lambda d: torch.acos(((l1 ** 2 + l2 ** 2 - d ** 2) / (2 * l1 * l2)).clamp(-1, 1))  # noqa: E731
    d = (target - hip).norm(dim=-1).clamp((l1 - l2).abs() + 1e-4, l1 + l2 - 1e-4)
    R_knee = axis_angle_to_matrix(n * (interior((ankle - hip).norm(dim=-1)) - interior(d))[..., None])
    moved = knee + (R_knee @ v[..., None])[..., 0]
    return rotation_between(moved - hip, target - hip), R_knee


def _plant_targets(ankle: Tensor, contact: Tensor, cfg: FootLockConfig) -> tuple[Tensor, Tensor]:
    """Per frame where a leg's ankle should be and how strongly (0..1). ankle (T, 3), contact (T,) bool
    -> target (T, 3), weight (T,). Each contact run pins the ankle's ground position (x, z) to its
    mean over the run (at most ``cfg.max_pin`` away); the weight eases in and out over ``cfg.blend``
    frames around the run."""
    T = ankle.shape[0]
    target, weight = ankle.clone(), torch.zeros(T, dtype=ankle.dtype)
    for a, b in unknown_runs(~contact):
        if b - a < cfg.min_run:
            continue
        lo, hi = max(0, a - cfg.blend), min(T, b + cfg.blend)
        t = torch.arange(lo, hi, dtype=ankle.dtype)
        w = ((t - (a - cfg.blend)) / (cfg.blend + 1)).clamp(max=1).minimum(((b - 1 + cfg.blend) - t) / (cfg.blend + 1))
        w = w.clamp(0, 1)
        keep = w > weight[lo:hi]
        # the pin, but never further than cfg.max_pin from where the foot was generated: a foot that
        # glides far while low is more likely a shuffle than one planted spot
        off = ankle[a:b, [0, 2]].mean(0) - ankle[lo:hi][:, [0, 2]]                   # (n, 2)
        off = off * (cfg.max_pin / off.norm(dim=-1, keepdim=True).clamp(min=cfg.max_pin))
        target[lo:hi, 0] = torch.where(keep, ankle[lo:hi, 0] + off[:, 0], target[lo:hi, 0])
        target[lo:hi, 2] = torch.where(keep, ankle[lo:hi, 2] + off[:, 1], target[lo:hi, 2])
        weight[lo:hi] = torch.maximum(weight[lo:hi], w)
    return target, weight


def ease_in(free: Tensor, n: int) -> Tensor:
    """(B, T) bool -> (B, T) weights: 0 on frames that are not free, rising linearly to 1 over the
    n free frames next to them (so a correction fades in instead of jumping)."""
    w = free.to(torch.float64)
    fixed = (~free).to(torch.float64)[:, None]                                  # (B, 1, T)
    for k in range(1, n + 1):
        near = torch.nn.functional.max_pool1d(fixed, 2 * k + 1, stride=1, padding=k)[:, 0] > 0
        w = torch.where(near & free, w.clamp(max=k / (n + 1)), w)
    return w


def plant_feet(motion: Motion, free: Tensor | None = None, cfg: FootLockConfig = FootLockConfig()) -> Motion:
    """Stop planted feet sliding by two-bone leg IK: during each contact run of a leg (its ankle or
    foot in contact, or within ``cfg.low`` of its standing height) the ankle is held at one ground
    position, and no ankle or toe goes below the ground; the foot keeps its world orientation. World-frame motion (ground y = 0); free: (B, T)
    frames that may change (default all). Returns a new Motion."""
    B, T = motion.root_pos.shape[:2]
    pos, glob = (x.detach() for x in motion.fk())
    feet = pos[:, :, CONTACT_JOINTS]
    clear = foot_clearance(motion.scales).to(pos).reshape(B, 1, 4)
    contact = (motion.contacts > 0.5) | (feet[..., 1] - clear < cfg.low)         # (B, T, 4)
    free = torch.ones(B, T, dtype=torch.bool) if free is None else free.bool()
    ease = ease_in(free, cfg.fade).to(pos)                                      # (B, T)
    rot = motion.rot.clone()
    for (h, k, a), (ca, cf) in LEGS:
        target, weight = zip(*(_plant_targets(pos[b, :, a], contact[b, :, ca] | contact[b, :, cf], cfg)
                               for b in range(B)))
        target, weight = torch.stack(target), torch.stack(weight) * ease            # (B, T, 3), (B, T)
        target = pos[:, :, a] + weight[..., None] * (target - pos[:, :, a])
        # nothing below the ground: the ankle high enough for itself and for its toe (whose offset
        # from the ankle is kept, the foot keeps its world orientation)
        floor = torch.maximum(clear[..., ca], clear[..., cf] - (feet[..., cf, 1] - feet[..., ca, 1]))
        target[..., 1] = target[..., 1] + ease * (target[..., 1].maximum(floor) - target[..., 1])
        R_hip, R_knee = two_bone_ik(pos[:, :, h], pos[:, :, k], pos[:, :, a], target, glob[:, :, k, :, 0])
        g_hip = R_hip @ glob[:, :, h]
        g_knee = R_hip @ R_knee @ glob[:, :, k]
        rot[:, :, h] = glob[:, :, PARENTS[h]].transpose(-1, -2) @ g_hip
        rot[:, :, k] = g_hip.transpose(-1, -2) @ g_knee
        rot[:, :, a] = g_knee.transpose(-1, -2) @ glob[:, :, a]
    return replace(motion, rot=rot)
