"""Footstep planning: where each foot is planted and how it swings, from the blended controls.

A foot is either planted (its footprint fixed on the ground, the foot pivoting about the heel after
heel strike and about the toe before toe-off, so the contact joint never slides) or swinging from its
lift-off pose to the next footprint along a minimum-jerk path with a clearance bump. A foot lifts off
(a) in a gait, when its phase passes the duty factor; (b) when a forced swing starts (jumps, kicks);
(c) standing, when the body has moved away from it (a re-balancing step). Footprints are put where the
stepping path will be at landing (plus half a stance of travel in a gait).

Foot pitch convention: pitch > 0 raises the heel (turning about the toe joint), pitch < 0 raises the
toe (turning about the ankle joint); the foot orientation is Ry(yaw) Rx(pitch).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..rotations import axis_rotation, wrap_angle
from ..skeleton import SKELETON
from .actions import mj

LEG = 0.78              # m, the rest skeleton's hip-to-ankle reach (distances in controls are for it)
LAND_TIME = 0.15        # s from heel strike to foot flat (and for the heel raise to come in)
CONTACT_PITCH = 0.03    # rad: the heel / toe counts as touching within this pitch
STEP_DEV = 0.09         # footprint error (x leg reach) that triggers a re-balancing step
STEP_TIME = 0.35        # s, a re-balancing step's swing
OVERREACH = 0.75        # a planted ankle this far (x leg reach, horizontally) from its hip steps now


@dataclass
class FeetPlan:
    """ankle (B, T, 2, 3) world ankle-joint targets; yaw, pitch (B, T, 2) the foot orientation
    (``foot_rotation``); contact (B, T, 2, 2) (heel, toe) per foot, left first; forced (B, T, 2) bool:
    in a forced swing (the legs then follow the pelvis, see ``body.py``)."""
    ankle: Tensor
    yaw: Tensor
    pitch: Tensor
    contact: Tensor
    forced: Tensor


def foot_rotation(yaw: Tensor, pitch: Tensor) -> Tensor:
    """(...,), (...,) -> (..., 3, 3) = Ry(yaw) Rx(pitch)."""
    return axis_rotation("Y", yaw) @ axis_rotation("X", pitch)


def rotate_y(yaw: Tensor, v: Tensor) -> Tensor:
    """Ry(yaw) v without building matrices. (...,), (..., 3) -> (..., 3)."""
    c, s = torch.cos(yaw), torch.sin(yaw)
    v = v.expand(*torch.broadcast_shapes(v.shape[:-1], yaw.shape), 3)
    return torch.stack([c * v[..., 0] + s * v[..., 2], v[..., 1], -s * v[..., 0] + c * v[..., 2]], -1)


def rotate_x(angle: Tensor, v: Tensor) -> Tensor:
    """Rx(angle) v. (...,), (..., 3) -> (..., 3)."""
    c, s = torch.cos(angle), torch.sin(angle)
    v = v.expand(*torch.broadcast_shapes(v.shape[:-1], angle.shape), 3)
    return torch.stack([v[..., 0], c * v[..., 1] - s * v[..., 2], s * v[..., 1] + c * v[..., 2]], -1)


def ankle_from_footprint(fp: Tensor, yaw: Tensor, pitch: Tensor, foot: Tensor) -> Tensor:
    """Ankle position of a planted foot. fp (..., 3) flat-foot ankle position, yaw/pitch (...,),
    foot (..., 3) ankle->foot-joint offset -> (..., 3). Heel up pivots about the toe, toe up about the ankle."""
    about_toe = fp + rotate_y(yaw, foot - rotate_x(pitch, foot))
    return torch.where((pitch > 0)[..., None], about_toe, fp)


def remaining_frames(mask: Tensor) -> Tensor:
    """Frames left in each run of True, counting the current one. (B, T, ...) bool -> (B, T, ...) float."""
    out = torch.zeros(mask.shape, dtype=torch.float32)
    nxt = torch.zeros_like(out[:, 0])
    for t in range(mask.shape[1] - 1, -1, -1):
        nxt = (nxt + 1) * mask[:, t]
        out[:, t] = nxt
    return out


def _landing(idx: Tensor, nom: Tensor, nom_yaw: Tensor, extra: Tensor, extra_yaw: Tensor, pitch: Tensor,
             foot: Tensor, hips: Tensor) -> tuple[Tensor, ...]:
    """Footprints for landings at frames idx (B, T, 2): nominal + extra (B, T, 3) / extra_yaw (B, T), landing
    pitch (B, T). Returns footprint (B, T, 2, 3), yaw (B, T, 2), pitch (B, T, 2), ankle (B, T, 2, 3) and
    the hip then (B, T, 2, 3)."""
    b, f = torch.arange(idx.shape[0])[:, None, None], torch.arange(2)[None, None]
    fp = nom[b, idx, f] + extra[b, idx]
    yaw, p = nom_yaw[b, idx, f] + extra_yaw[b, idx], pitch[b, idx]
    return fp, yaw, p, ankle_from_footprint(fp, yaw, p, foot[:, None]), hips[b, idx, f]


def _pick(x: dict[str, Tensor], t: int, gait: Tensor, forced: Tensor) -> Tensor:
    """Frame t of x["gait"] where gait (B, 2), else of x["forced"] where forced, else of x["step"]."""
    a, b, s = x["gait"][:, t], x["forced"][:, t], x["step"][:, t]
    if a.dim() == 3:
        gait, forced = gait[..., None], forced[..., None]
    return torch.where(gait, a, torch.where(forced, b, s))


def _schedules(c: dict[str, Tensor], phase: Tensor, nom: Tensor, nom_yaw: Tensor, lead: Tensor,
               lead_yaw: Tensor, foot: Tensor, hips: Tensor, fps: float) -> tuple:
    """What does not depend on the step state, for every frame: gait weight g, duty d, cadence f
    (B, T, 1); foot phases psi and planted heel raise (B, T, 2); forced swings (B, T, 2) and any
    (B, T, 1); for each kind of swing ("gait", "forced", "step") started at each frame its duration
    (B, T, 2) frames and landing (``_landing``)."""
    B, T = phase.shape
    tt = torch.arange(T, dtype=torch.float32)[None, :, None]
    moving = mj((c["vel"].norm(dim=-1, keepdim=True) - 0.1) / 0.3)          # moving bodies step
    g = torch.where(c["gait"][..., None] < 0, 0.0, torch.maximum(c["gait"][..., None], moving))
    f, d = c["cadence"][..., None], c["duty"][..., None]
    psi = torch.remainder(phase[..., None] + torch.tensor([0.0, 0.5]), 1.0)
    heel_up = c["toe"][..., None] * mj((psi - 0.55 * d) / (0.45 * d)) * ((g - 0.5) / 0.3).clamp(0, 1)
    forced = c["force"] > 0.5
    dur = {"gait": torch.maximum((1 - psi) / f, 0.6 * (1 - d) / f).clamp(min=0.15) * fps,
           "forced": remaining_frames(forced), "step": torch.full((B, T, 2), STEP_TIME * fps)}
    zero3, zero = torch.zeros(B, T, 3), torch.zeros(B, T)
    extra = {"gait": (lead, lead_yaw, c["heel"]), "forced": (zero3, zero, zero), "step": (lead, lead_yaw, zero)}
    cand = {k: _landing((tt + v + (4.0 if k == "forced" else 0.0)).round().long().clamp(max=T - 1), nom, nom_yaw,
                        *extra[k], foot, hips) for k, v in dur.items()}
    return g, d, f, psi, heel_up, forced, forced.any(-1, keepdim=True), dur, cand


def plan_feet(c: dict[str, Tensor], nom: Tensor, nom_yaw: Tensor, lead: Tensor, lead_yaw: Tensor,
              phase: Tensor, lift: Tensor, foot: Tensor, hips: Tensor, reach: Tensor,
              fps: float) -> FeetPlan:
    """Run the step state machine frame by frame, vectorised over the batch; everything that does not
    depend on the state is precomputed (``_schedules``).

    c: control tracks (B, T, ...); nom (B, T, 2, 3) / nom_yaw (B, T, 2): where each foot stands in a
    neutral stance at each frame (flat-foot ankle position, yaw); lead (B, T, 3) / lead_yaw (B, T): half
    a stance of travel / turn; phase (B, T) gait cycles; lift (B, T, 2, 3) world offsets of a foot in a
    forced swing (kicks); foot (B, 2, 3)
    ankle->toe offsets; hips (B, T, 2, 3) hip positions (height unused); reach (B, 2) leg reach.
    """
    B, T = phase.shape
    g, d, f, psi, heel_up, forced, any_forced, dur, cand = _schedules(c, phase, nom, nom_yaw, lead, lead_yaw,
                                                                       foot, hips, fps)
    gait_ready = (g > 0.5) & (psi >= d) & ~any_forced
    min_stance, two_support = 0.25 * d / f, d >= 0.5
    standing = (g <= 0.5) & ~any_forced & (c["gait"][..., None] >= 0)
    stance = torch.ones(B, 2, dtype=torch.bool)
    fp, fyaw = nom[:, 0].clone(), nom_yaw[:, 0].clone()
    t_land, land_pitch, t0, t1 = torch.full((B, 2), -1e3), torch.zeros(B, 2), torch.zeros(B, 2), torch.zeros(B, 2)
    p0, yaw0, pitch0, clear = torch.zeros(B, 2, 3), torch.zeros(B, 2), torch.zeros(B, 2), torch.zeros(B, 2)
    tgt = (torch.zeros(B, 2, 3), torch.zeros(B, 2), torch.zeros(B, 2), torch.zeros(B, 2, 3), torch.zeros(B, 2, 3))
    rel0 = torch.zeros(B, 2, 3)                          # (tgt: footprint, yaw, pitch, ankle, hip at landing)
    in_force = torch.zeros(B, 2, dtype=torch.bool)
    out_ankle, out_yaw, out_pitch, out_contact, out_forced = [], [], [], [], []
    for t in range(T):
        land = ~stance & (t >= t1)
        fp, fyaw = torch.where(land[..., None], tgt[0], fp), torch.where(land, tgt[1], fyaw)
        land_pitch, t_land = torch.where(land, tgt[2], land_pitch), torch.where(land, float(t), t_land)
        stance = stance | land
        # planted feet: heel strike rolls to flat, the heel rises towards toe-off
        since = (t - t_land) / fps
        settle = mj(since / LAND_TIME)
        s_pitch = land_pitch * (1 - settle) + heel_up[:, t] * settle
        s_ankle = ankle_from_footprint(fp, fyaw, s_pitch, foot)
        away = (s_ankle - hips[:, t])[..., [0, 2]].norm(dim=-1) / reach
        over = stance & (away > OVERREACH) & ~any_forced[:, t]
        gait_lift = (stance & gait_ready[:, t] & (since >= min_stance[:, t]) & (stance.flip(1) | ~two_support[:, t])
                     | over & (stance.flip(1) | (d[:, t] < 0.55)) & (g[:, t] > 0.5))
        forced_lift = stance & forced[:, t]
        dev = (fp - nom[:, t])[..., [0, 2]].norm(dim=-1) + 0.1 * wrap_angle(fyaw - nom_yaw[:, t]).abs()
        # re-balancing steps when standing; any planted foot left too far behind by the body steps too
        both_down = stance.all(-1, keepdim=True) & (since.min(-1, keepdim=True).values >= 0.15)
        dev = (dev * standing[:, t] + over * 10.0) * both_down
        step = (dev == dev.max(-1, keepdim=True).values) & (dev > STEP_DEV * reach)
        lift_now = gait_lift | forced_lift | step
        if lift_now.any():
            up, up3 = lift_now, lift_now[..., None]
            t0, t1 = torch.where(up, float(t), t0), torch.where(up, t + _pick(dur, t, gait_lift, forced_lift), t1)
            p0, rel0 = torch.where(up3, s_ankle, p0), torch.where(up3, s_ankle - hips[:, t], rel0)
            yaw0, pitch0 = torch.where(up, fyaw, yaw0), torch.where(up, s_pitch, pitch0)
            tgt = tuple(torch.where(up if i in (1, 2) else up3, _pick({k: v[i] for k, v in cand.items()}, t,
                                                                     gait_lift, forced_lift), tgt[i])
                        for i in range(5))
            clear = torch.where(up, c["clear"][:, t, None] * reach / LEG, clear)
            in_force = torch.where(up, forced_lift, in_force)
            stance = stance & ~up
        ankle, yaw, pitch = _swing_pose(t, t0, t1, p0, yaw0, pitch0, tgt, clear, lift[:, t] * in_force[..., None],
                                        foot, hips[:, t], rel0)
        st = stance | lift_now            # a foot lifting off this frame is still at its stance pose
        out_ankle.append(torch.where(st[..., None], s_ankle, ankle))
        out_yaw.append(torch.where(st, fyaw, yaw))
        out_pitch.append(torch.where(st, s_pitch, pitch))
        out_contact.append(torch.stack([st & (s_pitch <= CONTACT_PITCH), st & (s_pitch >= -CONTACT_PITCH)], -1))
        out_forced.append(in_force & ~st)
    return FeetPlan(*(torch.stack(x, 1) for x in (out_ankle, out_yaw, out_pitch, out_contact, out_forced)))


def _swing_pose(t: int, t0, t1, p0, yaw0, pitch0, tgt, clear, lift, foot, hip, rel0):
    """Swinging foot pose at frame t: minimum-jerk from the lift-off pose to the landing pose ``tgt``
    (see plan_feet), carried along with the hip in mid-swing (from its lift-off offset rel0 to its
    landing offset, so a fast gait's foot does not trail behind), plus a clearance bump (highest early
    in the swing) and the kick offset. All (B, 2) or (B, 2, 3). Returns ankle (B, 2, 3), yaw (B, 2), pitch (B, 2)."""
    _, tgt_yaw, tgt_pitch, tgt_ankle, tgt_hip = tgt
    s = ((t - t0) / (t1 - t0).clamp(min=1e-3)).clamp(0, 1)
    m = mj(s)[..., None]
    mid = 16 * s ** 2 * (1 - s) ** 2                                     # 0 -> 1 -> 0, flat at the ends
    world = p0 + (tgt_ankle - p0) * m
    carried = hip + rel0 + (tgt_ankle - tgt_hip - rel0) * m
    lift = lift * (mj(4 * s) * mj(4 * (1 - s)))[..., None]              # a late-starting kick eases in
    ankle = world + (carried - world) * (mid[..., None] * torch.tensor([1.0, 0.0, 1.0])) + lift
    lift_off = 89.9 * s ** 2 * (1 - s) ** 6                            # 0 -> 1 (at s = 1/4) -> 0, flat ends
    y = ankle[..., 1] + clear * lift_off
    yaw = yaw0 + wrap_angle(tgt_yaw - yaw0) * m[..., 0]
    pitch = pitch0 + (tgt_pitch - pitch0) * m[..., 0]
    toe_y = y + rotate_x(pitch, foot)[..., 1]
    y = y + (SKELETON.sole_height - toe_y).clamp(min=0)              # the toe never dips into the ground
    return torch.cat([ankle[..., :1], y[..., None], ankle[..., 2:]], -1), yaw, pitch
