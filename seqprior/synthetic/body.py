"""Control tracks -> pelvis trajectory, footsteps, leg IK, spine/head/arm rotations: a full pose per frame."""
from __future__ import annotations

import math
from dataclasses import replace

import torch
import torch.nn.functional as F
from torch import Tensor

from ..rotations import axis_rotation
from ..skeleton import NUM_JOINTS, SKELETON, scaled_offsets
from .actions import ABD, COLLAR, ELBOW, FLEX, TWIST
from .anatomy import ELBOW_MAX, arm_direction, elbow_flexion, left_shoulder, leg_ik, leg_reach, mirror, \
    spine_rotation
from .feet import FeetPlan, foot_rotation, plan_feet, rotate_y

STANCE_KNEE = 0.08      # rad: knee flexion of a "straight" planted leg; sets the highest pelvis
LOWEST = 0.45          # the pelvis never goes below this fraction of its highest desired height
LEAD = 0.38           # a footprint lands this fraction of its stance ahead of the pelvis
FLIGHT_REACH = 0.985   # in flight the ankles stay within this much of the leg's reach below the hips
SWING_REACH = 1.12     # a swinging foot's target may be this much beyond the leg's reach
SPINE_SHARE = (0.4, 0.35, 0.25)
SIDES = (1.0, -1.0)     # left, right
_I = SKELETON.index


def _erode_blur(x: Tensor, radius: int) -> Tensor:
    """Running minimum then a Gaussian blur of the same radius: smooth and never above x. (B, T) -> (B, T)."""
    low = -F.max_pool1d(-x[:, None], 2 * radius + 1, stride=1, padding=radius)
    k = torch.exp(-0.5 * (torch.arange(-radius, radius + 1, dtype=x.dtype) / (radius / 2)) ** 2)
    low = F.pad(low, (radius, radius), mode="replicate")
    return F.conv1d(low, (k / k.sum()).view(1, 1, -1))[:, 0]


def _smin(a: Tensor, b: Tensor, k: float) -> Tensor:
    """Smooth minimum, never above min(a, b)."""
    return -k * torch.logaddexp(-a / k, -b / k)


def _pelvis_height(y_des: Tensor, root_xz: Tensor, hip_rel: Tensor, plan: FeetPlan, reach: Tensor) -> Tensor:
    """Highest smooth pelvis height at most y_des (B, T) with every planted ankle target within ``reach``
    (B, 2) of its hip, swinging ones within SWING_REACH times that (the IK stretches the leg towards
    them), feet in a forced swing free; root_xz (B, T, 3) (y ignored), hip_rel (B, T, 2, 3)."""
    ankle = plan.ankle
    reach = reach[:, None] * torch.where(plan.contact.any(-1), 1.0, SWING_REACH)
    dh = (root_xz[:, :, None] + hip_rel - ankle)[..., [0, 2]].norm(dim=-1)
    bound = ankle[..., 1] + torch.sqrt((reach ** 2 - dh ** 2).clamp(min=1e-4)) - hip_rel[..., 1]
    bound = torch.where(plan.forced, torch.inf, bound).min(-1).values.clamp(max=1e3)
    bound = torch.maximum(bound, LOWEST * y_des.amax(1, keepdim=True))        # rather slide than fall
    return _smin(y_des, _erode_blur(bound, 3), 0.01)


def _arms(c: dict[str, Tensor], G3: Tensor, level: Tensor, cyc: Tensor) -> list[Tensor]:
    """Collar, shoulder, elbow local rotations for left then right, each (B, T, 3, 3). The arm direction
    tracks are in the level body frame ``level`` (B, T, 3, 3); G3 (B, T, 3, 3) is spine3's global rotation."""
    out = []
    for side, key in zip(SIDES, ("arm_l", "arm_r")):
        p = c[key]
        swing = -side * c["swing"] * torch.cos(cyc)            # an arm swings with the opposite leg
        d = arm_direction(p[..., FLEX] + swing, p[..., ABD])
        d = torch.stack([side * d[..., 0], d[..., 1], d[..., 2]], -1)
        collar = axis_rotation("Z", side * p[..., COLLAR])
        d_c = ((G3 @ collar).transpose(-1, -2) @ level @ d[..., None])[..., 0]
        if side > 0:
            shoulder = left_shoulder(d_c, p[..., TWIST])
        else:
            shoulder = mirror(left_shoulder(d_c * torch.tensor([-1.0, 1.0, 1.0]), p[..., TWIST]))
        elbow = (p[..., ELBOW] + 0.4 * swing.clamp(min=0)).clamp(0.0, ELBOW_MAX)
        out.append((collar, shoulder, elbow_flexion(elbow, side)))
    return [r for trio in zip(*out) for r in trio]      # collar_l, collar_r, shoulder_l, ..., elbow_r


def synthesize(c: dict[str, Tensor], scales: Tensor, fps: float, g: torch.Generator, window: slice
               ) -> tuple[Tensor, Tensor, Tensor]:
    """Pose the frames ``window`` of control tracks c (B, T, ...) that include a pre- and post-roll;
    scales (B, 4). Returns root position (B, W, 3), local rotations (B, W, 22, 3, 3), contacts (B, W, 4) bool."""
    B, T = c["gait"].shape
    off = scaled_offsets(scales)                                         # (B, J, 3)
    s = (scales[:, 0] * scales[:, 3])[:, None]                           # leg length scale (B, 1)
    hip_off, thigh, shank, foot = (off[:, [_I(f"left_{n}"), _I(f"right_{n}")]]
                                   for n in ("hip", "knee", "ankle", "foot"))
    flat_y = SKELETON.sole_height - foot[..., 1]                         # (B, 2) ankle height, foot flat
    reach = leg_reach(thigh, shank, STANCE_KNEE)                         # (B, 2)
    # stepping path (heading, position) and gait phase
    yaw = 2 * math.pi * torch.rand(B, 1, generator=g) + torch.cumsum(c["yaw_rate"], 1) / fps
    zeros = torch.zeros(B, T)
    vel = rotate_y(yaw, torch.stack([c["vel"][..., 0], zeros, c["vel"][..., 1]], -1))
    path = torch.cumsum(vel, 1) / fps
    phase = torch.rand(B, 1, generator=g) + torch.cumsum(c["cadence"], 1) / fps
    cyc, duty = 2 * math.pi * phase, c["duty"]
    nom, nom_yaw = _neutral_feet(c, path, yaw, s, (hip_off + thigh + shank)[..., 2], flat_y)
    lead = LEAD * duty / c["cadence"]                                    # s of travel a footprint is put ahead
    # pelvis: offsets from the path, gait sway and bob, orientation
    body = c["body"] * s[..., None]
    sway = c["sway"] * s * torch.cos(cyc - math.pi * duty)
    root_xz = path + rotate_y(yaw, torch.stack([body[..., 0] + sway, zeros, body[..., 2]], -1))
    stand_y = (flat_y + reach - hip_off[..., 1]).mean(-1, keepdim=True)  # straight legs under the hips
    y_des = stand_y + body[..., 1] + c["bob"] * s * torch.cos(2 * cyc - 2 * math.pi * duty)
    pel_yaw = yaw + c["pelvis"][..., 1] - c["twist"] * torch.cos(cyc)
    G0 = axis_rotation("Y", pel_yaw) @ axis_rotation("X", c["pelvis"][..., 0]) \
        @ axis_rotation("Z", c["pelvis"][..., 2])
    hip_rel = (G0[:, :, None] @ hip_off[:, None, :, :, None])[..., 0]   # (B, T, 2, 3)
    plan = plan_feet(c, nom, nom_yaw, vel * lead[..., None], c["yaw_rate"] * lead, phase,
                     rotate_y(yaw[..., None], c["lift"] * s[..., None, None]), foot,
                     root_xz[:, :, None] + hip_rel, reach, fps)
    y = _pelvis_height(y_des, root_xz, hip_rel, plan, reach)
    root = torch.stack([root_xz[..., 0], y, root_xz[..., 2]], -1)
    # feet in a forced swing (jumps) hang from the pelvis at least nearly straight
    floor = y[..., None] + hip_rel[..., 1] - FLIGHT_REACH * reach[:, None]
    lifted = torch.where(plan.forced, torch.maximum(plan.ankle[..., 1], floor), plan.ankle[..., 1])
    plan = replace(plan, ankle=torch.cat([plan.ankle[..., :1], lifted[..., None], plan.ankle[..., 2:]], -1))
    # from here on only the window's frames
    c = {k: v[:, window] for k, v in c.items()}
    root, G0, hip_rel = root[:, window], G0[:, window], hip_rel[:, window]
    pel_yaw, cyc = pel_yaw[:, window], cyc[:, window]
    plan = FeetPlan(*(x[:, window] for x in (plan.ankle, plan.yaw, plan.pitch, plan.contact, plan.forced)))
    joints = _upper_body(c, G0, pel_yaw, cyc)
    legs = _legs(root, G0, hip_rel, plan, thigh, shank, pel_yaw)
    for i, name in enumerate(("hip", "knee", "ankle")):
        joints[f"left_{name}"], joints[f"right_{name}"] = legs[i][:, :, 0], legs[i][:, :, 1]
    eye = torch.eye(3).expand_as(G0)                                     # feet and wrists: no own motion
    rot = torch.stack([joints.get(n, eye) for n in SKELETON.names], 2)
    assert rot.shape[2] == NUM_JOINTS
    return root, rot, plan.contact.flatten(-2)


def _neutral_feet(c: dict[str, Tensor], path: Tensor, yaw: Tensor, s: Tensor, z0: Tensor, flat_y: Tensor
                  ) -> tuple[Tensor, Tensor]:
    """Where each foot stands in a neutral stance along the path: flat-foot ankle positions (B, T, 2, 3)
    and foot yaws (B, T, 2). path (B, T, 3), yaw (B, T), s (B, 1) leg scale, z0 / flat_y (B, 2) the
    ankle's forward offset under a straight leg and its height with the foot flat."""
    B, T = yaw.shape
    side = torch.tensor(SIDES)
    x = side * c["width"][..., None] * s[..., None]
    body = torch.stack([x, torch.zeros_like(x), z0[:, None].expand(B, T, 2)], -1)
    nom = path[:, :, None] + rotate_y(yaw[..., None], body)
    nom = torch.cat([nom[..., :1], flat_y[:, None, :, None].expand(B, T, 2, 1), nom[..., 2:]], -1)
    return nom, yaw[..., None] + side * c["toe_out"][..., None]


def _upper_body(c: dict[str, Tensor], G0: Tensor, pel_yaw: Tensor, cyc: Tensor) -> dict[str, Tensor]:
    """Pelvis, spine, neck, head and arm local rotations {name: (B, T, 3, 3)}; the torso counter-rotates
    against the gait's pelvis twist and the head keeps looking ahead while the torso leans."""
    zeros = torch.zeros_like(pel_yaw)
    torso = c["torso"] + torch.stack([zeros, 1.5 * c["twist"] * torch.cos(cyc), zeros], -1)
    S = [spine_rotation(torso * share) for share in SPINE_SHARE]
    head = c["head"] - torch.stack([0.6 * (c["pelvis"][..., 0] + c["torso"][..., 0]),
                                    0.5 * c["twist"] * torch.cos(cyc), zeros], -1)
    arms = _arms(c, G0 @ S[0] @ S[1] @ S[2], axis_rotation("Y", pel_yaw), cyc)
    joints = {"pelvis": G0, "spine1": S[0], "spine2": S[1], "spine3": S[2], "neck": spine_rotation(0.4 * head),
              "head": spine_rotation(0.6 * head)}
    for i, name in enumerate(("collar", "shoulder", "elbow")):
        joints[f"left_{name}"], joints[f"right_{name}"] = arms[2 * i], arms[2 * i + 1]
    return joints


def _legs(root: Tensor, G0: Tensor, hip_rel: Tensor, plan: FeetPlan, thigh: Tensor, shank: Tensor,
          pel_yaw: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Hip, knee, ankle local rotations (B, T, 2, 3, 3) reaching the planned ankles with the knees
    pointing forward (and up when the leg itself points forward, as in a kick or when seated)."""
    hips = root[:, :, None] + hip_rel
    heading = lambda a: torch.stack([torch.sin(a), torch.zeros_like(a), torch.cos(a)], -1)
    fwd = F.normalize(heading(plan.yaw) + heading(pel_yaw)[:, :, None], dim=-1)    # between foot and pelvis
    leg_dir = F.normalize(plan.ankle - hips, dim=-1)
    up = torch.tensor([0.0, 1.0, 0.0])
    pole = fwd + up * 2 * (leg_dir * fwd).sum(-1, keepdim=True).clamp(min=0)
    G0 = G0[:, :, None].expand(*hips.shape[:3], 3, 3)
    return leg_ik(hips, plan.ankle, pole, G0, thigh[:, None].expand_as(hips), shank[:, None].expand_as(hips),
                  foot_rotation(plan.yaw, plan.pitch))
