"""The motion vocabulary. An action fills smooth CONTROL tracks over the whole (pre-rolled) window:
body velocity and turn rate, gait cadence and style, pelvis offsets, torso/head/arm angles, forced foot
swings (jumps, kicks). Two actions are composed by blending their tracks (``compose.py``); the feet and
legs are then derived from the blended controls, so transitions never make the feet slide.

Distances are for a 1.69 m person (scaled by the legs later); angles in radians; times in seconds from
the window's first frame. Arm tracks are (flex, abd, twist, elbow, collar), see ``anatomy.arm_direction``
(flex/abd relative to the level body frame, so a hanging arm stays vertical when the torso bends).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor

G = 9.81
TRACKS: dict[str, tuple[int, ...]] = {
    "vel": (2,),        # body-frame velocity (left, forward) m/s
    "yaw_rate": (),     # rad/s
    "gait": (),         # 1: cyclic stepping (also whenever moving), 0: standing, < 0: feet held (push-off)
    "cadence": (),      # gait cycles per second
    "duty": (),         # stance fraction of a cycle per foot
    "clear": (),        # swing foot clearance, m
    "heel": (),         # foot pitch at landing (< 0: heel strike, toe up)
    "toe": (),          # foot pitch at toe-off (heel raised)
    "width": (),        # half stance width, m
    "toe_out": (),      # foot yaw outwards, rad
    "body": (3,),       # pelvis offset from the stepping path (left, up, forward), m
    "pelvis": (3,),     # pelvis (pitch, yaw, roll)
    "torso": (3,),      # whole spine (pitch, yaw, roll), spread over spine1-3
    "head": (3,),       # neck + head (pitch, yaw, roll) relative to level
    "arm_l": (5,), "arm_r": (5,),
    "swing": (),        # arm swing amplitude with the gait, rad
    "sway": (),         # lateral pelvis sway with the gait, m
    "twist": (),        # pelvis yaw oscillation with the gait, rad
    "bob": (),          # vertical pelvis oscillation with the gait, m (> 0: high at mid-stance)
    "force": (2,),      # 1 while a foot must be in the air (left, right)
    "lift": (2, 3),     # extra body-frame offset of a swinging foot (kicks), m
}
FLEX, ABD, TWIST, ELBOW, COLLAR = range(5)


@dataclass
class Ctx:
    """What an action sees: time axis t (T,), per motion the span [s0, s1] (B, 1) in which it leads,
    ``ends`` (B, 1) bool: it must finish by s1 (a transition follows), ``first`` (B, 1) bool: it is the
    window's first action (so it may be under way at the start), per-window style, the generator."""
    t: Tensor
    s0: Tensor
    s1: Tensor
    ends: Tensor
    first: Tensor
    style: dict[str, Tensor]
    gen: torch.Generator

    @property
    def B(self) -> int:
        return self.s0.shape[0]

    def u(self, lo: float, hi: float) -> Tensor:
        """(B, 1) uniform in [lo, hi)."""
        return lo + (hi - lo) * torch.rand(self.B, 1, generator=self.gen)

    def coin(self, p: float) -> Tensor:
        """(B, 1) bool, True with probability p."""
        return torch.rand(self.B, 1, generator=self.gen) < p

    def sign(self) -> Tensor:
        """(B, 1) +-1: which side (+1 left) does a one-sided action."""
        return torch.where(self.coin(0.5), 1.0, -1.0)

    def event(self, dur: Tensor) -> Tensor:
        """(B, 1) start time of an event lasting dur (B, 1) so it is seen: a first action's may be under
        way at s0, a second one's starts after s0; it ends before s1 when a transition follows (even if
        that leaves little of it in the window), else it may run past the window's end."""
        lo = self.s0 - 0.3 * dur * self.first
        hi = self.s1 - torch.where(self.ends, dur, 0.6 * dur)
        late = torch.where(self.first, hi, lo)           # no room: a first action ends early, a second starts late
        return torch.where(hi < lo, late, lo + (hi - lo) * torch.rand(self.B, 1, generator=self.gen))


def mj(x: Tensor) -> Tensor:
    """Minimum-jerk 0 -> 1 on [0, 1] (zero velocity and acceleration at both ends)."""
    x = x.clamp(0.0, 1.0)
    return x * x * x * (10 - 15 * x + 6 * x * x)


def ramp(t: Tensor, t0: Tensor, dur: Tensor) -> Tensor:
    """(T,), (B, 1), (B, 1) -> (B, T): 0 before t0, 1 after t0 + dur."""
    return mj((t - t0) / dur)


def pulse(t: Tensor, t0: Tensor, up: Tensor, hold: Tensor, down: Tensor) -> Tensor:
    """(B, T) smooth 0 -> 1 (from t0, taking ``up``) -> hold -> 0 (taking ``down``)."""
    return ramp(t, t0, up) - ramp(t, t0 + up + hold, down)


def _arm(c: dict, side: Tensor, values: dict[int, Tensor], weight: Tensor) -> None:
    """Blend the arm on ``side`` (B, 1) towards ``values`` {component: (B, 1) or (B, T)} by weight (B, T)."""
    for key, is_side in (("arm_l", side > 0), ("arm_r", side < 0)):
        for i, v in values.items():
            new = c[key][..., i] * (1 - weight) + v * weight
            c[key][..., i] = torch.where(is_side, new, c[key][..., i])


def base(x: Ctx) -> dict[str, Tensor]:
    """Relaxed standing: every track at its default, with the window's body style."""
    B, T = x.B, x.t.shape[0]
    c = {k: torch.zeros(B, T, *shape) for k, shape in TRACKS.items()}
    st = x.style
    c["cadence"] += 0.9
    c["duty"] += 0.62
    c["clear"] += 0.06
    c["heel"] -= 0.2
    c["toe"] += 0.4
    c["width"] += st["width"]
    c["toe_out"] += st["toe_out"]
    c["torso"][..., 0] += st["lean"]
    for key in ("arm_l", "arm_r"):
        c[key][..., ABD] += st["abd"]
        c[key][..., ELBOW] += st["elbow"]
    return c


def idle(x: Ctx) -> dict[str, Tensor]:
    """Weight shifts from leg to leg, looking around, slight arm sway."""
    c = base(x)
    ph = x.u(0, 2 * math.pi)
    shift = torch.sin(2 * math.pi * x.u(0.12, 0.35) * x.t + ph) * x.u(0.015, 0.05)
    c["body"][..., 0] += shift
    c["pelvis"][..., 2] += 2.5 * shift                  # the loaded hip rises
    c["torso"][..., 2] -= 1.5 * shift
    c["head"][..., 1] += x.u(-0.5, 0.5) * torch.sin(2 * math.pi * x.u(0.05, 0.25) * x.t + x.u(0, 6.3))
    c["head"][..., 0] += x.u(-0.1, 0.2)
    for key in ("arm_l", "arm_r"):
        c[key][..., FLEX] += 0.06 * torch.sin(2 * math.pi * x.u(0.1, 0.3) * x.t + x.u(0, 6.3))
    return c


def _locomotion(x: Ctx, speed: Tensor, direction: Tensor) -> tuple[dict[str, Tensor], Tensor]:
    """Shared gait set-up: a speed profile that is steady, starts or stops (chosen at random), velocity
    along ``direction`` (B, 2) body-frame unit vector. Returns the tracks and the profile (B, T)."""
    c = base(x)
    t_e = x.event(torch.full((x.B, 1), 1.0))
    dur = x.u(0.6, 1.1)
    mode = torch.rand(x.B, 1, generator=x.gen)
    prof = torch.where(mode < 0.2, ramp(x.t, t_e, dur), torch.ones(x.B, x.t.shape[0]))
    prof = torch.where(mode > 0.8, 1 - ramp(x.t, t_e, dur), prof)
    c["vel"] += speed[..., None] * prof[..., None] * direction[:, None, :]
    c["gait"] += mj((prof * speed - 0.08) / 0.2)
    return c, prof


def walk(x: Ctx) -> dict[str, Tensor]:
    """Walking at 0.7-1.6 m/s, straight or on a curve, sometimes starting or stopping."""
    v = x.u(0.7, 1.6) * x.style["speed"]
    c, prof = _locomotion(x, v, torch.tensor([[0.0, 1.0]]).expand(x.B, 2))
    c["cadence"] = c["cadence"] * 0 + 0.62 + 0.22 * v + x.u(-0.05, 0.05)
    c["yaw_rate"] += torch.where(x.coin(0.5), x.u(-0.7, 0.7), torch.zeros(x.B, 1)) * prof
    c["duty"] += x.u(-0.02, 0.03) - 0.03 * (v - 1.2)
    c["clear"] += x.u(-0.02, 0.02)
    c["heel"] -= x.u(0.0, 0.12)
    c["toe"] += x.u(0.2, 0.45) * prof
    c["swing"] += x.u(0.2, 0.4) * (v / 1.3).clamp(max=1.3) * prof
    c["twist"] += x.u(0.03, 0.08) * prof
    c["sway"] += x.u(0.01, 0.025) * prof
    c["torso"][..., 0] += 0.04 * v * prof
    for key in ("arm_l", "arm_r"):
        c[key][..., ELBOW] += x.u(0.05, 0.3) * prof
    return c


def run(x: Ctx) -> dict[str, Tensor]:
    """Running at 2-3.8 m/s: flight phases, forward lean, bent elbows, big arm swing."""
    v = x.u(2.0, 3.8) * x.style["speed"]
    c, prof = _locomotion(x, v, torch.tensor([[0.0, 1.0]]).expand(x.B, 2))
    c["cadence"] = c["cadence"] * 0 + 1.18 + 0.07 * v + x.u(-0.05, 0.05)
    c["duty"] = c["duty"] * 0 + (0.4 - 0.04 * (v - 2.0)) * prof + 0.62 * (1 - prof)
    c["yaw_rate"] += torch.where(x.coin(0.4), x.u(-0.5, 0.5), torch.zeros(x.B, 1)) * prof
    c["clear"] += (0.05 + 0.06 * v) * prof
    c["heel"] += 0.15 * prof
    c["toe"] += 0.2 * prof
    c["bob"] -= x.u(0.01, 0.03) * prof
    c["swing"] += x.u(0.45, 0.7) * prof
    c["twist"] += x.u(0.04, 0.08) * prof
    c["sway"] += 0.01 * prof
    c["torso"][..., 0] += x.u(0.08, 0.18) * prof
    for key in ("arm_l", "arm_r"):
        c[key][..., ELBOW] += x.u(1.0, 1.4) * prof
        c[key][..., ABD] += 0.1 * prof
    return c


def side_step(x: Ctx) -> dict[str, Tensor]:
    """Side steps to the left or right."""
    v = x.u(0.25, 0.6)
    c, prof = _locomotion(x, v, torch.cat([x.sign(), torch.zeros(x.B, 1)], 1))
    c["cadence"] = c["cadence"] * 0 + x.u(0.75, 1.0)
    c["heel"] = c["heel"] * 0 - 0.02
    c["toe"] = c["toe"] * 0 + 0.1
    c["clear"] += x.u(-0.02, 0.01)
    c["width"] += 0.015
    c["swing"] += 0.05 * prof
    return c


def back_step(x: Ctx) -> dict[str, Tensor]:
    """Walking backwards: short steps landing toe first."""
    v = x.u(0.3, 0.8)
    c, prof = _locomotion(x, v, torch.tensor([[0.0, -1.0]]).expand(x.B, 2))
    c["cadence"] = c["cadence"] * 0 + x.u(0.75, 0.95)
    c["heel"] = c["heel"] * 0 + x.u(0.05, 0.15)
    c["toe"] = c["toe"] * 0 + x.u(0.05, 0.15)
    c["clear"] += x.u(-0.02, 0.0)
    c["swing"] += 0.12 * prof
    c["torso"][..., 0] -= 0.04 * prof
    return c


def turn(x: Ctx) -> dict[str, Tensor]:
    """Turning on the spot by 90-200 degrees, stepping round; the head leads."""
    c = base(x)
    rate, angle = x.u(1.2, 2.4), x.u(0.5 * math.pi, 1.1 * math.pi)
    dur = angle / rate
    t_e = x.event(dur + 0.3)
    prof = pulse(x.t, t_e, torch.full_like(dur, 0.3), (dur - 0.3).clamp(min=0), torch.full_like(dur, 0.3))
    side = x.sign()
    c["yaw_rate"] += side * rate * prof
    c["gait"] += mj(prof * 3 - 0.5)
    c["cadence"] = c["cadence"] * 0 + x.u(0.9, 1.1)
    c["heel"] = c["heel"] * 0
    c["toe"] = c["toe"] * 0 + 0.15
    c["clear"] -= 0.02
    c["head"][..., 1] += side * 0.35 * prof
    c["torso"][..., 1] += side * 0.12 * prof
    return c


def sit(x: Ctx) -> dict[str, Tensor]:
    """Sit down on an unseen seat, stay, stand up (each part as time allows)."""
    c = base(x)
    down, hold, up = x.u(0.9, 1.3), x.u(0.4, 1.8), x.u(0.9, 1.3)
    p = pulse(x.t, x.event(down + hold + up), down, hold, up)
    transit = 4 * p * (1 - p)                              # leaning forward while going down or up
    c["body"][..., 1] -= x.u(0.38, 0.45) * p
    c["body"][..., 2] -= x.u(0.28, 0.36) * p
    c["pelvis"][..., 0] += 0.3 * transit - 0.18 * p
    c["torso"][..., 0] += x.u(0.35, 0.55) * transit + 0.12 * p
    for key in ("arm_l", "arm_r"):                         # hands towards the thighs
        c[key][..., FLEX] += x.u(0.3, 0.7) * p
        c[key][..., ELBOW] += x.u(0.5, 1.0) * p
    return c


def squat(x: Ctx) -> dict[str, Tensor]:
    """One to three squats, arms forward for balance."""
    c = base(x)
    period = x.u(1.6, 2.6)
    reps = torch.randint(1, 4, (x.B, 1), generator=x.gen)
    t_e = x.event(period)
    tau = (x.t - t_e) / period
    p = torch.where((tau >= 0) & (tau <= reps), 0.5 - 0.5 * torch.cos(2 * math.pi * tau), torch.zeros_like(tau))
    c["body"][..., 1] -= x.u(0.28, 0.4) * p
    c["body"][..., 2] -= x.u(0.06, 0.14) * p
    c["pelvis"][..., 0] += 0.25 * p
    c["torso"][..., 0] += x.u(0.25, 0.45) * p
    for key in ("arm_l", "arm_r"):
        c[key][..., FLEX] += x.u(0.9, 1.4) * p
    return c


def _crouched(x: Ctx, c: dict[str, Tensor], p: Tensor) -> None:
    """Add a crouch of weight p (B, T) to tracks c."""
    c["body"][..., 1] -= x.u(0.22, 0.34) * p
    c["body"][..., 2] -= 0.05 * p
    c["pelvis"][..., 0] += 0.2 * p
    c["torso"][..., 0] += x.u(0.3, 0.5) * p
    c["head"][..., 0] -= 0.2 * p
    for key in ("arm_l", "arm_r"):
        c[key][..., FLEX] += x.u(0.3, 0.6) * p
        c[key][..., ELBOW] += x.u(0.5, 0.9) * p


def crouch(x: Ctx) -> dict[str, Tensor]:
    """Going down into a crouch (and sometimes back up)."""
    c = base(x)
    down = x.u(0.5, 0.9)
    hold = torch.where(x.coin(0.5), x.u(0.5, 1.5), torch.full((x.B, 1), 10.0))
    _crouched(x, c, pulse(x.t, x.event(down + 0.5), down, hold, x.u(0.5, 0.9)))
    return c


def crouch_walk(x: Ctx) -> dict[str, Tensor]:
    """Walking slowly in a crouch."""
    v = x.u(0.3, 0.7)
    c, prof = _locomotion(x, v, torch.tensor([[0.0, 1.0]]).expand(x.B, 2))
    _crouched(x, c, torch.ones_like(prof))
    c["cadence"] = c["cadence"] * 0 + x.u(0.65, 0.85)
    c["duty"] += 0.03
    c["clear"] -= 0.01
    c["heel"] += 0.1
    c["toe"] -= 0.15
    c["swing"] += 0.1 * prof
    return c


def _hermite(tau: Tensor, dur: Tensor, p0, v0, p1, v1) -> Tensor:
    """Cubic Hermite from (p0, v0) to (p1, v1) over dur, at times tau in [0, dur]."""
    s = (tau / dur).clamp(0, 1)
    return ((2 * s ** 3 - 3 * s ** 2 + 1) * p0 + (s ** 3 - 2 * s ** 2 + s) * dur * v0
            + (-2 * s ** 3 + 3 * s ** 2) * p1 + (s ** 3 - s ** 2) * dur * v1)


def _jump(x: Ctx, distance: Tensor) -> dict[str, Tensor]:
    """Counter-movement jump: crouch, push off, ballistic flight (both feet forced up), land into a
    crouch, recover. distance (B, 1): forward travel."""
    c = base(x)
    h = x.u(0.06, 0.25)
    v0 = torch.sqrt(2 * G * h)
    flight = 2 * v0 / G
    prep, c1, c2 = x.u(0.3, 0.45), x.u(0.12, 0.22), x.u(0.08, 0.16)
    push, absorb, rec = torch.minimum(x.u(0.14, 0.2), 3 * c1 / v0), x.u(0.12, 0.2), x.u(0.35, 0.6)
    ta = x.event(prep + push + flight + absorb + rec)
    tb, toff = ta + prep, ta + prep + push
    tland = toff + flight
    tc = tland + absorb
    t = x.t.expand(x.B, -1)
    y = -c1 * ramp(t, ta, prep)
    y = torch.where(t > tb, _hermite(t - tb, push, -c1, 0.0, 0.0, v0), y)
    y = torch.where(t > toff, v0 * (t - toff) - 0.5 * G * (t - toff) ** 2, y)
    y = torch.where(t > tland, _hermite(t - tland, absorb, 0.0, -v0, -c2, 0.0), y)
    y = torch.where(t > tc, -c2 * (1 - ramp(t, tc, rec)), y)
    c["body"][..., 1] += y
    c["force"] += ((t >= toff) & (t < tland)).float()[..., None]
    c["gait"] -= ((t >= ta) & (t < tc + rec)).float()
    c["vel"][..., 1] += distance / (flight + 0.5 * push + 0.5 * absorb) * pulse(t, tb, push, flight, absorb)
    back, up = x.u(0.5, 0.9), x.u(1.5, 2.4)
    swing = -back * ramp(t, ta, prep) + (back + up) * ramp(t, tb - 0.1, push + 0.35) \
        - (up - 0.4) * ramp(t, tland, absorb + 0.1) - 0.4 * ramp(t, tc, rec)
    lean = 0.35 * ramp(t, ta, prep) - 0.45 * ramp(t, tb, push) + 0.3 * ramp(t, tland, absorb) \
        - 0.2 * ramp(t, tc, rec)
    c["torso"][..., 0] += lean
    c["pelvis"][..., 0] += 0.5 * lean
    for key in ("arm_l", "arm_r"):
        c[key][..., FLEX] += swing
    c["heel"] *= 0
    return c


def jump(x: Ctx) -> dict[str, Tensor]:
    """Jumping in place."""
    return _jump(x, torch.zeros(x.B, 1))


def jump_forward(x: Ctx) -> dict[str, Tensor]:
    """A standing long jump of 0.3-1.0 m."""
    return _jump(x, x.u(0.3, 1.0))


def kick(x: Ctx) -> dict[str, Tensor]:
    """A front kick with one leg (forced swing lifted forward and up), weight on the other."""
    c = base(x)
    side, dur = x.sign(), x.u(0.6, 0.9)
    t0 = x.event(dur + 0.5) + 0.25
    t = x.t.expand(x.B, -1)
    inside = (t >= t0) & (t < t0 + dur)
    bell = torch.where(inside, torch.sin(math.pi * (t - t0) / dur) ** 2, torch.zeros_like(t))
    c["force"][..., 0] += (inside & (side > 0)).float()
    c["force"][..., 1] += (inside & (side < 0)).float()
    lift = torch.cat([torch.zeros(x.B, 1), x.u(0.3, 0.55), x.u(0.35, 0.6)], 1)    # (B, 3) body frame
    c["lift"][:, :, 0] += (bell * (side > 0))[..., None] * lift[:, None]
    c["lift"][:, :, 1] += (bell * (side < 0))[..., None] * lift[:, None]
    shift = pulse(t, t0 - 0.25, torch.full_like(dur, 0.25), dur, torch.full_like(dur, 0.3))
    c["body"][..., 0] -= side * 0.05 * shift                 # over the standing leg
    c["torso"][..., 0] -= x.u(0.05, 0.2) * bell
    for key in ("arm_l", "arm_r"):
        c[key][..., ABD] += 0.5 * shift
        c[key][..., ELBOW] += 0.6 * shift
    return c


def reach(x: Ctx) -> dict[str, Tensor]:
    """Reaching out with one arm, forward/up/sideways/down, leaning into it."""
    c = base(x)
    side = x.sign()
    out, hold, back = x.u(0.5, 0.8), x.u(0.3, 1.0), x.u(0.5, 0.8)
    p = pulse(x.t, x.event(out + hold + back), out, hold, back)
    flex, abd = x.u(0.5, 2.3), x.u(-0.1, 0.9)
    _arm(c, side, {FLEX: flex, ABD: abd, ELBOW: x.u(0.0, 0.3), COLLAR: x.u(0.0, 0.2)}, p)
    c["torso"][..., 0] += x.u(0.0, 0.35) * p * (flex < 1.2)
    c["torso"][..., 1] -= side * x.u(0.0, 0.3) * p
    c["head"][..., 1] += side * abd * 0.6 * p
    c["head"][..., 0] -= 0.4 * (flex - 1.2) * p
    return c


def wave(x: Ctx) -> dict[str, Tensor]:
    """Waving with one hand raised, forearm up, the elbow swinging."""
    c = base(x)
    side = x.sign()
    p = pulse(x.t, x.event(x.u(1.5, 3.0)), x.u(0.4, 0.6), x.u(1.0, 2.2), x.u(0.4, 0.6))
    osc = 0.35 * torch.sin(2 * math.pi * x.u(1.5, 2.5) * x.t + x.u(0, 6.3))
    _arm(c, side, {FLEX: -x.u(0.0, 0.3), ABD: x.u(1.9, 2.4), TWIST: -x.u(1.3, 1.6),
                   ELBOW: 1.1 + osc * p, COLLAR: x.u(0.1, 0.25)}, p)
    c["head"][..., 1] += side * x.u(0.0, 0.3) * p
    return c


def point(x: Ctx) -> dict[str, Tensor]:
    """Pointing with a straight arm, looking where it points."""
    c = base(x)
    side = x.sign()
    p = pulse(x.t, x.event(x.u(1.3, 2.6)), x.u(0.3, 0.5), x.u(0.6, 1.5), x.u(0.4, 0.6))
    abd = x.u(0.0, 1.0)
    _arm(c, side, {FLEX: x.u(1.2, 1.8), ABD: abd, ELBOW: x.u(0.0, 0.15), TWIST: -0.3}, p)
    c["head"][..., 1] += side * abd * 0.7 * p
    c["torso"][..., 1] += side * 0.2 * abd * p
    return c


def punch(x: Ctx) -> dict[str, Tensor]:
    """Guard up, then two to four alternating straight punches with a torso twist."""
    c = base(x)
    interval, n = x.u(0.4, 0.7), torch.randint(2, 5, (x.B, 1), generator=x.gen)
    t_e = x.event(0.4 + n * interval + 0.4)
    guard = pulse(x.t, t_e, torch.full_like(t_e, 0.4), n * interval, torch.full_like(t_e, 0.4))
    first = x.sign()
    ext = {1.0: torch.zeros(x.B, x.t.shape[0]), -1.0: torch.zeros(x.B, x.t.shape[0])}
    out, back = x.u(0.13, 0.18), x.u(0.2, 0.26)
    for k in range(4):
        e = pulse(x.t, t_e + 0.4 + k * interval, out, 0.05 * out, back) * (k < n)
        for s in (1.0, -1.0):
            ext[s] = ext[s] + e * ((first * (-1) ** k) == s)
    for s in (1.0, -1.0):
        side = torch.full((x.B, 1), s)
        _arm(c, side, {FLEX: x.u(0.5, 0.8), ABD: x.u(0.15, 0.35), ELBOW: x.u(1.9, 2.2)}, guard)
        _arm(c, side, {FLEX: x.u(1.4, 1.6), ABD: 0.1, ELBOW: 0.1}, ext[s])
    c["torso"][..., 1] -= 0.3 * (ext[1.0] - ext[-1.0])
    c["torso"][..., 0] += 0.08 * guard
    c["width"] += 0.02 * guard
    return c


def pick_up(x: Ctx) -> dict[str, Tensor]:
    """Bending over (hips and knees) to pick something up from low, then coming up holding it."""
    c = base(x)
    down, hold, up = x.u(0.7, 1.0), x.u(0.3, 0.8), x.u(0.7, 1.0)
    t_e = x.event(down + hold + up)
    p = pulse(x.t, t_e, down, hold, up)
    c["pelvis"][..., 0] += x.u(0.45, 0.8) * p
    c["torso"][..., 0] += x.u(0.35, 0.6) * p
    c["body"][..., 1] -= x.u(0.05, 0.22) * p
    c["body"][..., 2] -= x.u(0.05, 0.12) * p
    c["head"][..., 0] += 0.2 * p
    carry = ramp(x.t, t_e + down + hold, up)
    both, side = x.coin(0.5), x.sign()
    for s in (1.0, -1.0):
        used = both | (side == s)
        w = p * used
        _arm(c, torch.full((x.B, 1), s), {FLEX: x.u(0.15, 0.4), ABD: 0.1, ELBOW: 0.1 + carry * x.u(0.6, 1.2)},
             torch.maximum(w, carry * used))
    return c


TOP_SPEED = {"walk": 1.6, "run": 3.8, "side_step": 0.6, "back_step": 0.8, "crouch_walk": 0.7}   # m/s, for blends
ACTIONS = {f.__name__: f for f in (idle, walk, run, side_step, back_step, turn, sit, squat, crouch,
                                   crouch_walk, jump, jump_forward, kick, reach, wave, point, punch, pick_up)}
