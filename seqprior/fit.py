"""The no-prior baseline: fit the skeleton to 2D keypoints by optimisation (HuMoR stages 1-2 in spirit).

Per person, every frame at once (batched over persons and frames): root position (T, 3), root and
local rotations in 6D (T, 22, 6) and the torso / arms / legs bone scales (the overall scale stays
fixed: monocular depth and body size are interchangeable). Objective: Geman-McClure robust,
confidence-weighted reprojection of the input format's virtual markers (pixels normalised by the
focal), joint velocity and acceleration smoothness, a pose regulariser (distance to a neutral
standing pose, knees and elbows bend one way only), a bone-scale prior and, optionally, an anchor
to an initial motion (``init``: e.g. a prior's reconstruction, refined by the same routine).
Stage 1 fits the root position and orientation per frame from the torso keypoints, starting from
four facing directions (towards, away, both sides) and keeping per frame the best; stage 2 fits
everything with the temporal terms, which also fill the frames without detection. Both stages run on
keyframes (every ``stride``-th frame and the last); the frames between are interpolated and smoothed
(refining an ``init`` with ``keep_detail``, the keyframes' changes are interpolated instead and applied
to the init's every frame).
What first-order steps fix slowly (the depth over time, bone scales, facing) varies slowly in time, so
at stride 2 the same iterations converge further at half the cost (held-out clips, 4 s: PA 101 -> 81
mm, WA 148 -> 116 mm; the refinement of a prior's motion at stride 2: WA 103 -> 72 mm clean).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .camera import Camera
from .ground import CONTACT_JOINTS, estimate_ground, foot_clearance, motion_contacts, to_world
from .keypoint_formats import (CANONICAL, FOOT_CONVENTION_SLOTS, KeypointFormat, calibrated, load_format,
                               marker_positions, rest_markers, to_canonical)
from .keypoints import resample_keypoints
from .motion import (ROTATIONS, Motion, correction_from_keyframes, keyframes, motion_at, motion_from_keyframes,
                     resample_motion, resample_time, same_rate, smooth_motion, source_positions)
from .progress import tick
from .rotations import axis_angle_to_matrix, axis_rotation, matrix_to_rot6d, rot6d_to_matrix, yaw_matrix
from .skeleton import JOINT_NAMES, LIMB_CHAINS, NUM_JOINTS, SKELETON, forward_kinematics, scaled_offsets
from .unseen_spans import grow_in_time

SCALE_RANGE = (0.6, 1.3)   # free bone scales (torso, arms, legs); CMU torsos retarget to ~0.7
TORSO_JOINTS = ("pelvis", "left_hip", "right_hip", "spine1", "spine2", "spine3", "neck", "left_collar",
                "right_collar", "head", "left_shoulder", "right_shoulder")
# canonical (BODY_25) slots on the feet: with none seen the height of the hips is a guess
FOOT_KEYPOINTS = tuple(CANONICAL.names.index(n) for n in ("RAnkle", "LAnkle", "LBigToe", "LSmallToe", "LHeel",
                                                          "RBigToe", "RSmallToe", "RHeel"))
# canonical (BODY_25) slot pairs whose length gives the depth: torso sides, thighs, shins
DEPTH_SEGMENTS = ((2, 9), (5, 12), (1, 8), (9, 10), (12, 13), (10, 11), (13, 14))
# hinge joints: (joint, hinge axis, side the child bone swings to when flexing), rest-pose axes
HINGES = (("left_knee", (1, 0, 0), (0, 0, -1)), ("right_knee", (1, 0, 0), (0, 0, -1)),
          ("left_elbow", (0, 1, 0), (0, 0, 1)), ("right_elbow", (0, 1, 0), (0, 0, 1)))
# neutral standing pose the regulariser pulls to: (joint, axis, degrees)
NEUTRAL = (("left_shoulder", "Z", -70.0), ("right_shoulder", "Z", 70.0), ("left_elbow", "Y", -15.0),
           ("right_elbow", "Y", 15.0), ("left_knee", "X", 8.0), ("right_knee", "X", 8.0))


@dataclass(frozen=True)
class FitConfig:
    iterations: tuple[int, int] = (200, 200)    # stage 1 (root, cheap: no FK over time), stage 2 (everything)
    lr: tuple[float, float] = (0.05, 0.04)
    sigma_m: float = 0.12                       # Geman-McClure scale of the reprojection residual, in metres
                                                # at the person's distance (pixels over the clip's pixels per
                                                # metre, ``pixels_per_metre``), so that the data term weighs the
                                                # same on every camera (the earlier fixed 40 px, 0.085 m at the
                                                # benchmark's cameras, weakened it 20 times on a 640 x 360
                                                # image). 12 held-out 4 s segments, four scenarios, 0.085 /
                                                # 0.12 / 0.16 m: mean PA 88.9 / 85.5 / 83.3, WA 149.7 / 148.9 /
                                                # 155.0 mm
    w_vel: float = 2e-5                         # per (m/s)^2 of joint velocity
    w_acc: float = 4e-6                         # per (m/s^2)^2 of joint acceleration (both twice the
                                                # earlier 1e-5 / 2e-6: 12 held-out 4 s segments, hidden
                                                # joints 176.1 -> 162.1 mm, PA 0.1-2.1 lower; 4x: hidden
                                                # 158.3 but clean WA 127.0 -> 131.6, 8x: clean PA 90)
    w_acc_pose: float = 0.0                     # per (m/s^2)^2 of the joints' acceleration about the root:
                                                # the pose's own jitter, the root's path left to the 2D. The
                                                # refinement uses it (``ReconstructConfig.refine_pose_smoothness``);
                                                # for the fit it was mixed (4 held-out clips, 4 s, seeds 0-2,
                                                # 2 x w_acc: PA clean 78.8 -> 77.0 mm, heavy noise 88.3 -> 90.0;
                                                # WA 128.8 -> 129.7 on the mean of four scenarios), so 0 there
    w_rot_smooth: float = 1e-3                  # per squared 6D change of a rotation per frame
    w_pose: float = 2e-3                        # squared distance of local rotations to the neutral pose
    w_limits: float = 0.1                       # hinge joints: off-axis rotation and over-extension
    w_scale: float = 1e-2                       # (log bone scale)^2
    w_upright: float = 0.05                     # 1 - cos(tilt of the pelvis from vertical)
    w_floor: float = 0.05                       # lowest foot on a common ground plane (see floor_penalty)
    floor_tau: float = 0.05                     # metres
    w_shift_vel: float = 0.01                   # refinement stage 1: per (m/s)^2 of the depth correction
    w_shift_acc: float = 0.05                   # refinement stage 1: per (m/s^2)^2 of it, but
    w_shift_acc_up: float = 5e-5                # of its height where no foot keypoint is seen (within
                                                # 0.2 s, ``feet_unseen``): there a prior's root moves with
                                                # the legless body it reads, and held back, the height the
                                                # 2D asks for came out as depth error (4 held-out clips,
                                                # 10 s, legs hidden for 4 s: WA 136.9 -> 120.3 mm; freed in
                                                # depth instead: 142.8); where a foot is seen, as before
    jitter: float = 0.01                        # radians of initial pose noise, breaks exact symmetries
    smooth_passes: int = 2                      # [1, 2, 1] / 4 passes over the result: per-frame 2D noise
                                                # the smoothness terms leave (one pass: accel error -25 %,
                                                # PA same; a second, for the fit and the refinement alike:
                                                # 4 s benchmark cases, accel -4 to -25 %, PA within 0.3
                                                # mm); stride - 1 more after interpolating between keyframes
    stride: int = 2                             # solve every stride-th frame (and the last), interpolate
                                                # the rest (see the module docstring; 4 measured about as
                                                # good for the fit, worse for fast motion in refinement)
    coarse_iterations: int = 0                  # > 0: stage 2 first runs this many steps on every 2nd
    coarse_lr: float = 0.05                     # keyframe (at coarse_lr), then iterations[1] on all
                                                # (``fit_coarse_to_fine``; measured for the fit from
                                                # scratch: hidden joints worse, so 0 there)
    calibrated_markers: bool = True             # explain the 2D by markers where a real body puts them
                                                # (keypoint_formats.calibrated), not by ours
    foot_keypoint_weight: float = 1.0           # factor on the confidence of the heel and toe keypoints:
                                                # 2D sources put them on the foot's surface or on the ankle
                                                # and toe joints (``FOOT_CONVENTION_SLOTS``), so they may
                                                # pull the feet by centimetres the ankles do not. The
                                                # refinement trusts them less (``ReconstructConfig.
                                                # refine_foot_keypoints``); for the fit 0.3 was mixed (4
                                                # held-out clips, 4 s, seeds 0-2: WA 2-9 mm lower, but
                                                # hidden joints 158.0 -> 167.0, and PA clean 79.8 -> 81.3
                                                # with the keypoints on the joints), so 1 there
    unslotted_keypoint_weight: float = 1.0      # the same for keypoints without a canonical slot (MediaPipe's
                                                # hands, mouth and inner and outer eyes): no calibration places
                                                # them and the prior and lifter never see them. The
                                                # refinement leaves them out (``ReconstructConfig.
                                                # refine_unslotted_keypoints``); for the fit 0 was mixed
                                                # (4 held-out clips, MediaPipe 2D, 4 s, seeds 0-2: WA 4.9-15.6
                                                # mm lower, hidden joints 160.6 -> 164.5), so 1 there
    relinearise: int = 0                        # > 0: stage 2's points from a first-order model of FK, rebuilt
                                                # at growing intervals of at most this many steps
                                                # (``linearised_refinement``); 0: exact FK at every step
                                                # (measured for the fit from scratch: 12 held-out 4 s
                                                # segments, clean PA 76.5 -> 78.5 mm, hidden joints 164.1
                                                # -> 168.7, and its CLI no faster; so 0 there)
    keep_detail: bool = False                   # with an init: the keyframes' changes are spread onto
                                                # the init's every frame (``correction_from_keyframes``)
                                                # instead of interpolating the keyframes themselves
    swap_ratio: float = 0.0                     # > 0, with an init: keyframes whose 2D the init's poses
                                                # explain with left and right traded (``swapped_back``) at
                                                # most this fraction of the error as given are traded back
    fps: float | None = 30.0                    # solve at this frame rate, the input resampled to it and
                                                # the result back (the stride, smoothing and weights were
                                                # tuned at 30 fps); None: at the input's


# ------------------------------------------------------------------------------------ fixed tables

def neutral_pose(dtype=torch.float32) -> Tensor:
    """(22, 3, 3) local rotations of the neutral standing pose (root identity, arms down)."""
    R = torch.eye(3, dtype=dtype).repeat(NUM_JOINTS, 1, 1)
    for name, axis, deg in NEUTRAL:
        R[JOINT_NAMES.index(name)] = axis_rotation(axis, torch.tensor(math.radians(deg), dtype=dtype))
    return R


def _hinge_tables(dtype) -> tuple[list[int], Tensor, Tensor, Tensor]:
    """Hinge joint ids, axes (H, 3), flex directions (H, 3), child bone directions at rest (H, 3)."""
    ids = [JOINT_NAMES.index(n) for n, _, _ in HINGES]
    child = [SKELETON.parents.index(j) for j in ids]   # knee -> ankle, elbow -> wrist
    bone = torch.nn.functional.normalize(SKELETON.offsets_tensor(dtype)[child], dim=-1)
    axes = torch.tensor([a for _, a, _ in HINGES], dtype=dtype)
    flex = torch.tensor([f for _, _, f in HINGES], dtype=dtype)
    return ids, axes, flex, bone


def _torso_keypoints(fmt: KeypointFormat) -> list[int]:
    torso = {JOINT_NAMES.index(n) for n in TORSO_JOINTS}
    return [k for k, j in enumerate(fmt.joints) if j in torso]


def _scales(logits: Tensor, overall: Tensor) -> Tensor:
    """(B, 3) unconstrained, (B, 1) fixed overall -> (B, 4) scales, free ones in SCALE_RANGE."""
    lo, hi = SCALE_RANGE
    return torch.cat([overall, lo + (hi - lo) * torch.sigmoid(logits)], -1)


def _scale_logits(scales: Tensor) -> Tensor:
    """Inverse of ``_scales`` for the free part. (B, 4) -> (B, 3)."""
    lo, hi = SCALE_RANGE
    u = ((scales[:, 1:] - lo) / (hi - lo)).clamp(0.02, 0.98)
    return torch.log(u / (1 - u))


# ------------------------------------------------------------------------------------ loss terms

def reprojection(markers: Tensor, kp: Tensor, cam: Camera, sigma_px: float | Tensor) -> Tensor:
    """Geman-McClure reprojection per frame. markers (B, T, K, 3) world, kp (B, T, K, 3) pixels +
    confidence, sigma_px a number or (B,) per person -> (B, T) confidence-weighted sum of
    rho((r / sigma)^2), r in pixels."""
    uv, _ = cam.project(markers)
    return _robust_sum(uv - kp[..., :2], kp[..., 2], sigma_px)


def _robust_sum(r: Tensor, conf: Tensor, sigma_px: float | Tensor) -> Tensor:
    """Residuals r (B, T, K, 2) in pixels, confidences (B, T, K), sigma a number or (B,) -> (B, T)
    confidence-weighted sums of rho(e) = e / (1 + e), e = (|r| / sigma)^2 (Geman-McClure)."""
    sigma = torch.as_tensor(sigma_px, dtype=r.dtype).reshape(-1, 1, 1, 1)
    e = (r / sigma).square().sum(-1)                                          # (B, T, K)
    return (conf * e / (1 + e)).sum(-1)


def smoothness(joints: Tensor, fps: float, acc_weight: Tensor | None = None) -> tuple[Tensor, Tensor]:
    """Mean squared joint velocity (m/s)^2 and acceleration (m/s^2)^2. joints (B, T, J, 3); acc_weight
    (broadcast to (B, T-2, J, 3)) weighs each squared acceleration component (None: 1)."""
    vel = (joints[:, 1:] - joints[:, :-1]) * fps
    acc = ((vel[:, 1:] - vel[:, :-1]) * fps).square()
    if acc_weight is not None:
        acc = acc * acc_weight
    zero = joints.new_zeros(())
    return (vel.square().sum(-1).mean() if vel.shape[1] else zero,
            acc.sum(-1).mean() if acc.shape[1] else zero)


def pose_penalty(local: Tensor, neutral: Tensor) -> Tensor:
    """Mean squared Frobenius distance of non-root local rotations (..., 22, 3, 3) to ``neutral``."""
    return (local[..., 1:, :, :] - neutral[1:]).square().sum((-1, -2)).mean()


def hinge_penalty(local: Tensor) -> Tensor:
    """Knees and elbows: rotation off their hinge axis, and bending the wrong way. (..., 22, 3, 3)."""
    ids, axes, flex, bone = _hinge_tables(local.dtype)
    R = local[..., ids, :, :]                                                  # (..., H, 3, 3)
    off_axis = ((R @ axes[..., None])[..., 0] - axes).square().sum(-1)
    bend = (((R @ bone[..., None])[..., 0] - bone) * flex).sum(-1)            # > 0: the natural way
    return (off_axis + torch.relu(-bend).square() * 10).mean()


# ------------------------------------------------------------------------------------ initialisation

def _fill_nearest(x: Tensor, valid: Tensor) -> Tensor:
    """Replace invalid frames by the nearest valid frame. x (B, T, ...), valid (B, T) bool."""
    B, T = valid.shape
    t = torch.arange(T, device=x.device).expand(B, T)
    big = 10 * T
    last = torch.where(valid, t, torch.full_like(t, -big)).cummax(1).values
    nxt = torch.where(valid, t, torch.full_like(t, 2 * big)).flip(1).cummin(1).values.flip(1)
    idx = torch.where(t - last <= nxt - t, last, nxt).clamp(0, T - 1)
    idx = torch.where(valid.any(1, keepdim=True), idx, t)
    return x.gather(1, idx.reshape(B, T, *([1] * (x.dim() - 2))).expand_as(x))


def _running_median(x: Tensor, radius: int) -> Tensor:
    """Median over a window of 2 * radius + 1 frames (edges replicated). (B, T) -> (B, T)."""
    pad = torch.cat([x[:, :1].expand(-1, radius), x, x[:, -1:].expand(-1, radius)], 1)
    return pad.unfold(1, 2 * radius + 1, 1).median(-1).values


def initial_root(kp: Tensor, fmt: KeypointFormat, cam: Camera) -> tuple[Tensor, Tensor]:
    """Root positions from the 2D body size and the torso centre. kp (B, T, K, 3) ->
    root (B, T, 3) gravity-view, valid (B, T) frames that had torso keypoints."""
    can = to_canonical(kp, fmt)                                               # (B, T, 25, 3)
    rest = rest_markers(CANONICAL).to(kp)
    a, b = [list(s) for s in zip(*DEPTH_SEGMENTS)]
    l2 = (can[..., a, :2] - can[..., b, :2]).norm(dim=-1)                     # (B, T, S)
    ok = (can[..., a, 2] > 0) & (can[..., b, 2] > 0)
    ratio = torch.where(ok, l2 / (rest[a] - rest[b]).norm(dim=-1), torch.zeros_like(l2))
    px_per_m = ratio.amax(-1)                                                  # least foreshortened segment
    torso = _torso_keypoints(fmt)
    conf = kp[..., torso, 2]
    valid = (px_per_m > 0) & (conf.sum(-1) > 0)
    centre = (kp[..., torso, :2] * conf[..., None]).sum(-2) / conf.sum(-1, keepdim=True).clamp(min=1e-6)
    depth = cam.focal / px_per_m.clamp(min=1e-3)
    depth = _running_median(_fill_nearest(torch.where(valid, depth, torch.full_like(depth, 4.0)), valid), 7)
    centre = _fill_nearest(centre, valid)
    ray = cam.rays(centre)
    forward = cam.R_c2w(kp.dtype)[:, 2]                                       # optical axis in the world
    root = ray * (depth / (ray @ forward).clamp(min=1e-3))[..., None]
    return root, valid


def feet_unseen(kp: Tensor, fmt: KeypointFormat, fps: float, reach_s: float = 0.2) -> Tensor:
    """1 in frames where no foot keypoint (ankles, heels, toes) is seen within ``reach_s`` seconds, else 0
    (a foot lost for a few frames leaves the height it gave). kp (B, T, K, 3) -> (B, T)."""
    seen = (to_canonical(kp, fmt)[..., FOOT_KEYPOINTS, 2] > 0).any(-1)               # (B, T)
    near = grow_in_time(seen[..., None], max(0, round(reach_s * fps)))[..., 0]
    return (~near).to(kp.dtype)


def weighted_keypoints(kp: Tensor, fmt: KeypointFormat, cfg: FitConfig) -> Tensor:
    """kp (B, T, K, 3) of format ``fmt`` with the confidences of its heel and toe keypoints times
    ``cfg.foot_keypoint_weight`` and of its keypoints without a canonical slot times
    ``cfg.unslotted_keypoint_weight``."""
    factor = [cfg.unslotted_keypoint_weight if s < 0 else cfg.foot_keypoint_weight if s in FOOT_CONVENTION_SLOTS
              else 1.0 for s in fmt.slots]
    if all(f == 1.0 for f in factor):
        return kp
    out = kp.clone()
    out[..., 2] *= kp.new_tensor(factor)
    return out


def pixels_per_metre(kp: Tensor, fmt: KeypointFormat, cam: Camera) -> Tensor:
    """How many pixels a metre spans at the person's distance over the clip: the focal over the median
    distance from the 2D body size (``initial_root``; 4 m without any torso). kp (B, T, K, 3) -> (B,)."""
    root, valid = initial_root(kp, fmt, cam)
    dist = root.norm(dim=-1).masked_fill(~valid, float("nan")).nanmedian(1).values.nan_to_num(4.0)
    return cam.focal / dist.clamp(min=0.5)


def residual_scale_px(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig) -> Tensor:
    """``cfg.sigma_m``, the robust scale of the 2D residual, in pixels at the person. kp (B, T, K, 3) -> (B,)."""
    return cfg.sigma_m * pixels_per_metre(kp, fmt, cam)


# ------------------------------------------------------------------------------------ the stages

def _adam(params: list[Tensor], lr: float, iters: int, closure, betas: tuple[float, float] = (0.9, 0.999),
          eps: float = 1e-8) -> None:
    """Adam with a cosine decay to 10 % of ``lr``; closure() returns the scalar loss. The same update as
    torch.optim.Adam, written out because constructing a torch.optim optimiser imports torch._dynamo
    (about 2 s per process in torch 2.13, more than a short clip's whole fit)."""
    b1, b2 = betas
    m = [torch.zeros_like(p) for p in params]
    v = [torch.zeros_like(p) for p in params]
    for i in range(iters):
        step_lr = lr * (0.1 + 0.45 * (1 + math.cos(math.pi * i / max(iters, 1))))
        grads = torch.autograd.grad(closure(), params, allow_unused=True)
        tick()
        with torch.no_grad():
            for p, g, mi, vi in zip(params, grads, m, v):
                if g is None:
                    g = torch.zeros_like(p)
                mi.lerp_(g, 1 - b1)
                vi.mul_(b2).addcmul_(g, g, value=1 - b2)
                denom = (vi / (1 - b2 ** (i + 1))).sqrt_().add_(eps)
                p.addcdiv_(mi, denom, value=-step_lr / (1 - b1 ** (i + 1)))


def fit_root(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig, local: Tensor,
             scales: Tensor, sigma_px: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """Stage 1: per-frame root position and orientation, and the torso scale, with the body held in
    ``local`` (B, 22, 3, 3), from the torso keypoints, tried facing four directions (the torso scale
    is free here so that a short torso is not explained by leaning towards the camera).
    kp (B, T, K, 3), sigma_px (B,) -> root (B, T, 3), root rotation (B, T, 3, 3), scales (B, 4)."""
    B, T, K, _ = kp.shape
    torso = _torso_keypoints(fmt)
    root0, _ = initial_root(kp, fmt, cam)
    yaws = torch.arange(4, dtype=kp.dtype) * (math.pi / 2)                    # 0 = facing away from the camera
    root = root0.repeat(4, 1, 1).clone().requires_grad_(True)                 # (4B, T, 3)
    r6 = matrix_to_rot6d(yaw_matrix(yaws).repeat_interleave(B, 0))[:, None].expand(4 * B, T, 6)
    r6 = r6.clone().requires_grad_(True)
    logits = _scale_logits(scales).repeat(4, 1).requires_grad_(True)          # (4B, 3), torso used
    obs, local4, overall = kp[:, :, torso].repeat(4, 1, 1, 1), local.repeat(4, 1, 1, 1), scales[:, :1].repeat(4, 1)

    def scales4() -> Tensor:
        s = _scales(logits, overall)
        return torch.cat([s[:, :2], torch.ones_like(s[:, 2:])], -1)        # only the torso is free

    def per_frame() -> Tensor:
        s = scales4()
        rel = _body_markers(local4, s, fmt)[:, None, torso]                   # (4B, 1, k, 3) around the root
        R = rot6d_to_matrix(r6)                                               # (4B, T, 3, 3)
        markers = root[:, :, None] + (R[:, :, None] @ rel[..., None])[..., 0]
        return (reprojection(markers, obs, cam, sigma_px.repeat(4)) + cfg.w_upright * (1 - R[..., 1, 1])
                + cfg.w_scale * torch.log(s[:, 1:2]).square())

    _adam([root, r6, logits], cfg.lr[0], cfg.iterations[0], lambda: per_frame().sum())
    with torch.no_grad():
        best = per_frame().reshape(4, B, T).argmin(0)                         # (B, T)
        pick = lambda x: x.reshape(4, B, T, *x.shape[2:]).gather(  # noqa: E731
            0, best[None].reshape(1, B, T, *([1] * (x.dim() - 2))).expand(1, B, T, *x.shape[2:]))[0]
        valid = kp[:, :, torso, 2].sum(-1) > 0
        # the torso scale of the facing direction that won the most frames
        wins = torch.nn.functional.one_hot(best, 4).sum(1).argmax(-1)          # (B,)
        out_scales = scales.clone()
        out_scales[:, 1] = scales4().reshape(4, B, 4)[wins, torch.arange(B), 1]
        return _fill_nearest(pick(root), valid), _fill_nearest(rot6d_to_matrix(pick(r6)), valid), out_scales


def _body_markers(local: Tensor, scales: Tensor, fmt: KeypointFormat) -> Tensor:
    """Markers of a body pose with the root at the origin. local (B, 22, 3, 3), scales (B, 4) -> (B, K, 3)."""
    pos, glob = forward_kinematics(local.new_zeros(local.shape[0], 3), local, scaled_offsets(scales))
    return marker_positions(pos, glob, fmt, scales[:, 0])


LEG_JOINTS = tuple(JOINT_NAMES.index(n) for n in LIMB_CHAINS["legs"])
ARM_JOINTS = tuple(JOINT_NAMES.index(n) for n in LIMB_CHAINS["arms"])


def mirror_permutations(fmt: KeypointFormat) -> list[list[int]]:
    """The left/right confusions a detector makes, as keypoint permutations of ``fmt``: every keypoint
    with its mirror, the legs' alone (side views) and the arms' alone (arms crossing)."""
    alone = lambda joints: [fmt.flip[k] if fmt.joints[k] in joints else k for k in range(len(fmt.flip))]  # noqa: E731
    return [list(fmt.flip), alone(LEG_JOINTS), alone(ARM_JOINTS)]


def aligned_reprojection(uv: Tensor, kp: Tensor, sigma_px: float | Tensor) -> Tensor:
    """``reprojection``'s robust error per frame after the best scale and shift of the projected
    points uv (B, T, K, 2) onto the keypoints kp (B, T, K, 3) in that frame (confidence-weighted least
    squares: the weak-perspective part of a placement error, which the refinement removes anyway).
    -> (B, T)."""
    w = kp[..., 2:]                                                              # (B, T, K, 1)
    n = w.sum(-2, keepdim=True).clamp(min=1e-6)
    uc = uv - (w * uv).sum(-2, keepdim=True) / n
    kc = kp[..., :2] - (w * kp[..., :2]).sum(-2, keepdim=True) / n
    scale = (w * uc * kc).sum((-2, -1), keepdim=True) / (w * uc.square()).sum((-2, -1), keepdim=True).clamp(min=1e-6)
    return _robust_sum(scale.clamp(min=0) * uc - kc, kp[..., 2], sigma_px)     # no half-turn: scale >= 0


def swapped_back(kp: Tensor, fmt: KeypointFormat, cam: Camera, motion: Motion, sigma_px: Tensor,
                 ratio: float, min_gain: float = 2.5) -> Tensor:
    """The 2D of the frames that ``motion``'s poses (gravity-view) explain with left and right traded
    (``mirror_permutations``) at ``ratio`` times the robust error as given or less, and better by
    ``min_gain`` or more (about two keypoints far off), traded back; errors after each frame's best
    scale and shift (``aligned_reprojection``), so that where the motion is placed does not judge.
    A detector's swaps cost in a per-frame fit to the 2D, while a regressor over time (the lifter)
    reads the pose through a few of them, so its poses can judge.
    kp (B, T, K, 3) pixels + confidence -> (B, T, K, 3)."""
    T = motion.frames
    with torch.no_grad():
        pos, glob = motion.fk()
        uv, _ = cam.project(marker_positions(pos, glob, fmt, motion.scales[:, :1].expand(-1, T)))
        given = aligned_reprojection(uv, kp, sigma_px)                             # (B, T)
        best, best_err = kp, given
        for perm in mirror_permutations(fmt):
            alt = kp[..., perm, :]
            err = aligned_reprojection(uv, alt, sigma_px)
            take = (err <= ratio * given) & (given - err >= min_gain) & (err < best_err)
            best = torch.where(take[..., None, None], alt, best)
            best_err = torch.where(take, err, best_err)
    return best


def group_chains(init: Motion, fmt: KeypointFormat) -> tuple[Tensor, Tensor]:
    """With the rotations of ``init`` held, its markers are affine in the bone scales (FK is linear in
    the offsets): markers = root + sum_g scale_g * chains[g] + fixed. Returns chains (B, T, 3, K, 3)
    for the torso, arms and legs groups and the fixed part (B, T, K, 3) (the markers' own offsets)."""
    B, T = init.batch, init.frames
    zero = init.root_pos.new_zeros(B, T, 3)
    overall = init.scales[:, :1]
    _, glob = init.fk()
    chains = []
    for g in range(1, 4):
        only = torch.ones_like(init.scales)
        only[:, 1:] = (torch.arange(1, 4) == g).to(only)                         # this group's bones alone
        pos, _ = forward_kinematics(zero, init.rot, (scaled_offsets(only) * overall[..., None])[:, None])
        chains.append(pos[..., list(fmt.joints), :])                              # the joints markers ride on
    fixed = marker_positions(torch.zeros_like(pos), glob, fmt, overall.expand(-1, T))
    return torch.stack(chains, 2), fixed


def fit_offset(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig, init: Motion,
               sigma_px: Tensor) -> tuple[Tensor, Tensor]:
    """Stage 1 with an initial motion: per-frame translations (B, T, 3) that place ``init``'s poses
    where the 2D puts them (a prior's own depths may be off: monocular depth comes only from body
    size), starting from the 2D-size depth estimate, and the bone scales (B, 4) of the torso, arms and
    legs with them (they set the size, so the depth: left to stage 2 they move slowly, and the depths
    with them). Cheap: with the poses held the markers are affine in the scales (``group_chains``).
    The correction itself must vary slowly, so the initial motion's own dynamics are kept
    (``w_shift_vel``, ``w_shift_acc``), in height less so where the feet are not seen
    (``w_shift_acc_up``, ``feet_unseen``)."""
    with torch.no_grad():
        chains, fixed = group_chains(init, fmt)
        scales0 = init.scales.clone()
        scales0[:, 1:] = scales0[:, 1:].clamp(*SCALE_RANGE)
    # start from one offset for the whole clip (the median of the per-frame 2D-size estimates): per-frame
    # sizes jump where limbs are hidden (a short torso alone reads as a far person)
    root0, valid = initial_root(kp, fmt, cam)
    d = (root0 - init.root_pos).masked_fill(~valid[..., None], float("nan"))
    guess = d.nanmedian(1, keepdim=True).values.nan_to_num(0.0).expand_as(d)   # no 2D at all: keep init
    shift = guess.clone().requires_grad_(True)
    logits = _scale_logits(scales0).requires_grad_(True)
    overall = scales0[:, :1]
    norm = kp[..., 2].sum().clamp(min=1.0)
    fps = float(init.fps)
    unseen = feet_unseen(kp, fmt, fps)                                           # (B, T)
    unseen = torch.maximum(torch.maximum(unseen[:, 2:], unseen[:, 1:-1]), unseen[:, :-2])    # (B, T-2)
    acc_w = torch.full((*unseen.shape, 1, 3), cfg.w_shift_acc, dtype=kp.dtype)  # (B, T-2, 1, 3)
    acc_w[..., 1] = cfg.w_shift_acc + (cfg.w_shift_acc_up - cfg.w_shift_acc) * unseen[..., None]

    def loss() -> Tensor:
        s = _scales(logits, overall)[:, 1:]                                      # (B, 3)
        markers = (init.root_pos + shift)[:, :, None] + fixed + (s[:, None, :, None, None] * chains).sum(2)
        vel, acc = smoothness(shift[:, :, None], fps, acc_w)                    # acc weighted: w_shift_acc(_up)
        return (reprojection(markers, kp, cam, sigma_px).sum() / norm
                + cfg.w_shift_vel * vel + acc + cfg.w_scale * torch.log(s).square().sum(-1).mean())

    _adam([shift, logits], cfg.lr[0], cfg.iterations[0], loss)
    return shift.detach(), _scales(logits, overall).detach()


def floor_penalty(joints: Tensor, ground: Tensor, clearance: Tensor, tau: float) -> Tensor:
    """The lowest foot of each frame stands on the ground plane y = ground (Geman-McClure with scale
    ``tau`` metres, so a frame in the air costs at most 1) and no foot goes below it.
    joints (B, T, 22, 3), ground (B,), clearance (B, 4) -> scalar."""
    h = joints[..., CONTACT_JOINTS, 1] - clearance[:, None] - ground[:, None, None]   # (B, T, 4)
    e = (h.amin(-1) / tau).square()
    return (e / (1 + e)).mean() + (torch.relu(-h) / tau).square().mean()


def _regularisers(cfg: FitConfig, pos: Tensor, local: Tensor, r6: Tensor, scales: Tensor, ground: Tensor,
                  fps: float, clearance: Tensor | None = None) -> Tensor:
    """Every stage-2 term but the data and the anchor. pos (B, T, 22, 3), local (B, T, 22, 3, 3),
    r6 (B, T, 22, 6), scales (B, 4), ground (B,), the feet's clearance (B, 4) (None: from the scales)
    -> scalar. Terms weighted 0 are not computed (the refinement turns the pose terms off: its anchor
    to the prior's poses stands in for them)."""
    total = pos.new_zeros(())
    if cfg.w_vel or cfg.w_acc:
        vel, acc = smoothness(pos, fps)
        total = cfg.w_vel * vel + cfg.w_acc * acc
    terms = ((cfg.w_acc_pose, lambda: smoothness(pos - pos[:, :, :1], fps)[1]),
             (cfg.w_rot_smooth, lambda: (r6[:, 1:] - r6[:, :-1]).square().sum((-1, -2)).mean().nan_to_num()),
             (cfg.w_pose, lambda: pose_penalty(local, neutral_pose(local.dtype))),
             (cfg.w_limits, lambda: hinge_penalty(local)),
             (cfg.w_scale, lambda: torch.log(scales[:, 1:]).square().sum(-1).mean()),
             (cfg.w_upright, lambda: (1 - local[:, :, 0, 1, 1]).mean()),
             (cfg.w_floor, lambda: floor_penalty(pos, ground, foot_clearance(scales) if clearance is None
                                                 else clearance, cfg.floor_tau)))
    return sum((w * term() for w, term in terms if w), total)


@dataclass(frozen=True)
class JointTargets:
    """Root-relative 3D joint positions to pull the fit towards (e.g. a lifter's): joints (B, T, 22, 3)
    gravity-view metres, weight (B, T, 22) >= 0 per joint and frame, and the term's overall weight
    (per squared metre of the weighted mean)."""
    joints: Tensor
    weight: Tensor
    scale: float


def joint_target_errors(pos: Tensor, targets: JointTargets) -> Tensor:
    """Weighted squared distances (B, T, 22) of root-relative joints pos (B, T, 22, 3) to the targets'."""
    return targets.weight * ((pos - pos[..., :1, :]) - targets.joints).square().sum(-1)


def joint_target_penalty(pos: Tensor, targets: JointTargets) -> Tensor:
    """Weighted mean squared distance of root-relative joints pos (B, T, 22, 3) to the targets' (scalar)."""
    return joint_target_errors(pos, targets).sum() / targets.weight.sum().clamp(min=1e-6)


def fit_all(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig, fps: float, start: Motion,
            anchor: Motion | None, anchor_weight: float | Tensor, targets: JointTargets | None,
            sigma_px: Tensor) -> Motion:
    """Stage 2: everything, with the temporal terms. ``start`` gives the initial values (gravity-view);
    sigma_px (B,) the robust scale per person."""
    if cfg.relinearise > 0:
        from .linearised_refinement import fit_all_linearised     # deferred: it builds on this module's terms
        return fit_all_linearised(kp, fmt, cam, cfg, fps, start, anchor, anchor_weight, targets, sigma_px)
    root = start.root_pos.clone().requires_grad_(True)
    r6 = matrix_to_rot6d(start.rot).clone().requires_grad_(True)
    logits = _scale_logits(start.scales).requires_grad_(True)
    ground = estimate_ground(start.fk()[0], None, start.scales).requires_grad_(True)
    overall = start.scales[:, :1]
    norm = kp[..., 2].sum().clamp(min=1.0)
    # the anchor holds the initial poses (all rotations), not the root positions: depth comes from the 2D
    target = None if anchor is None else anchor.features()[..., ROTATIONS].unflatten(-1, (NUM_JOINTS, 6))
    aw = torch.as_tensor(anchor_weight, dtype=kp.dtype).expand(*start.rot.shape[:3])     # (B, T, 22)

    def loss() -> Tensor:
        scales = _scales(logits, overall)
        local = rot6d_to_matrix(r6)
        pos, glob = forward_kinematics(root, local, scaled_offsets(scales)[:, None])
        markers = marker_positions(pos, glob, fmt, overall.expand(-1, pos.shape[1]))
        total = (reprojection(markers, kp, cam, sigma_px).sum() / norm
                 + _regularisers(cfg, pos, local, r6, scales, ground, fps))
        if target is not None and bool((aw > 0).any()):
            total = total + (aw * (matrix_to_rot6d(local) - target).square().sum(-1)).sum(-1).mean()
        if targets is not None:
            total = total + targets.scale * joint_target_penalty(pos, targets)
        return total

    _adam([root, r6, logits, ground], cfg.lr[1], cfg.iterations[1], loss)
    with torch.no_grad():
        return Motion(root.detach(), rot6d_to_matrix(r6.detach()), start.contacts, _scales(logits, overall).detach(),
                      fps)


def _per_frame_at(anchor_weight: float | Tensor, targets: JointTargets | None,
                  idx: Tensor) -> tuple[float | Tensor, JointTargets | None]:
    """The frames ``idx`` (N,) of the per-frame inputs of ``fit_all``: a (B, T, 22) anchor weight (a
    number stays as it is) and the targets' joints and weights."""
    if torch.is_tensor(anchor_weight) and anchor_weight.dim() >= 2:
        anchor_weight = anchor_weight[:, idx]
    if targets is not None:
        targets = replace(targets, joints=targets.joints[:, idx], weight=targets.weight[:, idx])
    return anchor_weight, targets


def fit_coarse_to_fine(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig, fps: float, start: Motion,
                       anchor: Motion | None, anchor_weight: float | Tensor, targets: JointTargets | None,
                       sigma_px: Tensor) -> Motion:
    """Stage 2 (``fit_all``) first on every 2nd frame of ``kp`` (B, N, K, 3) for ``cfg.coarse_iterations``
    steps, interpolated back to all N, then on all N for ``cfg.iterations[1]`` (none: the interpolated
    coarse result). The coarse steps cost about half as much and do what first-order steps do slowly
    (depth over time, bone scales); the fine ones restore fast motion. Per-frame inputs (``anchor``,
    an (B, N, 22) ``anchor_weight``, ``targets``) are taken at the same frames."""
    if cfg.coarse_iterations <= 0:
        return fit_all(kp, fmt, cam, cfg, fps, start, anchor, anchor_weight, targets, sigma_px)
    N = kp.shape[1]
    idx = keyframes(N, 2)
    at = lambda m: None if m is None else motion_at(m, idx, fps / 2)  # noqa: E731
    aw, sub = _per_frame_at(anchor_weight, targets, idx)
    coarse_cfg = replace(cfg, iterations=(cfg.iterations[0], cfg.coarse_iterations), lr=(cfg.lr[0], cfg.coarse_lr))
    coarse = fit_all(kp[:, idx], fmt, cam, coarse_cfg, fps / 2, at(start), at(anchor), aw, sub, sigma_px)
    mid = motion_from_keyframes(coarse, idx, N, fps)
    if cfg.iterations[1] <= 0:
        return mid
    return fit_all(kp, fmt, cam, cfg, fps, mid, anchor, anchor_weight, targets, sigma_px)


def _start_from_scratch(kp: Tensor, fmt: KeypointFormat, cam: Camera, cfg: FitConfig, fps: float,
                        generator: torch.Generator, sigma_px: Tensor) -> Motion:
    B, T, _, _ = kp.shape
    scales = torch.ones(B, 4, dtype=kp.dtype)
    local = neutral_pose(kp.dtype).expand(B, NUM_JOINTS, 3, 3)
    root, root_rot, scales = fit_root(kp, fmt, cam, cfg, local, scales, sigma_px)
    noise = torch.randn(B, 1, NUM_JOINTS, 3, generator=generator, dtype=kp.dtype) * cfg.jitter
    rot = (local[:, None] @ axis_angle_to_matrix(noise)).expand(B, T, NUM_JOINTS, 3, 3).clone()
    rot[:, :, 0] = root_rot
    return Motion(root, rot, kp.new_zeros(B, T, 4), scales, fps)


def fit(kp, cam: Camera, cfg: FitConfig = FitConfig(), init: Motion | None = None,
        anchor_weight: float | Tensor = 0.0, generator: torch.Generator | None = None,
        targets: JointTargets | None = None) -> Motion:
    """Fit the skeleton to a ``Keypoints`` track set (P persons). Returns a world-frame Motion
    (batch = persons, ground at y = 0, the camera at height -ground) with contacts from foot height
    and speed. ``init``: an initial gravity-view motion (B = P) to start from and, with
    ``anchor_weight`` > 0 (a number, or per joint and frame (B, T, 22)), stay close to (distance of
    the 6D rotations); ``targets``: root-relative joints to pull stage 2 towards. Both stages run on
    the keyframes of ``cfg.stride``; the frames between are interpolated and smoothed.
    Same inputs and generator, same output."""
    generator = generator or torch.Generator().manual_seed(0)
    fps = float(kp.fps or 30.0)
    if cfg.fps and kp.frames > 1 and not same_rate(fps, cfg.fps):
        return _fit_at_rate(kp, cam, cfg, init, anchor_weight, generator, targets)
    fmt = marker_format(kp.format, cfg)
    T = kp.frames
    idx = keyframes(T, cfg.stride)
    fps_k = fps / max(1, cfg.stride)
    obs = weighted_keypoints(kp.data.float()[:, idx], fmt, cfg)                # (P, N, K, 3)
    sigma_px = residual_scale_px(obs, fmt, cam, cfg)                           # (P,)
    if init is None:
        start, anchor = _start_from_scratch(obs, fmt, cam, cfg, fps_k, generator, sigma_px), None
    else:
        d = init.detach()
        d = replace(d, root_pos=d.root_pos.float(), rot=d.rot.float(), scales=d.scales.float())
        init = motion_at(d, idx, fps_k)
        shift, scales = fit_offset(obs, fmt, cam, cfg, init, sigma_px)
        start = replace(init, root_pos=init.root_pos + shift, scales=scales)
        anchor = start
        if cfg.swap_ratio > 0:
            obs = swapped_back(obs, fmt, cam, start, sigma_px, cfg.swap_ratio)
    anchor_weight, targets = _per_frame_at(anchor_weight, targets, idx)
    gv = fit_coarse_to_fine(obs, fmt, cam, cfg, fps_k, start, anchor, anchor_weight, targets, sigma_px)
    # linear interpolation kinks at every keyframe: stride - 1 more smoothing passes take them out
    if init is not None and cfg.keep_detail:
        gv = correction_from_keyframes(replace(d, fps=fps), gv, idx)
    else:
        gv = motion_from_keyframes(gv, idx, T, fps)
    gv = smooth_motion(gv, cfg.smooth_passes + max(1, cfg.stride) - 1)
    return place_on_ground(gv)


def marker_format(name: str, cfg: FitConfig) -> KeypointFormat:
    """The keypoint format ``name`` with the markers the fit explains the 2D by (``cfg.calibrated_markers``)."""
    fmt = load_format(name)
    return calibrated(fmt) if cfg.calibrated_markers else fmt


def _fit_at_rate(kp, cam: Camera, cfg: FitConfig, init: Motion | None, anchor_weight: float | Tensor,
                 generator: torch.Generator, targets: JointTargets | None) -> Motion:
    """``fit`` at ``cfg.fps``: the keypoints and every per-frame input (``init`` at the keypoints' frames,
    an (B, T, 22) anchor weight, the targets) resampled to it, the result resampled back."""
    fps = float(kp.fps or 30.0)
    pos = source_positions(kp.frames, fps, cfg.fps)
    if torch.is_tensor(anchor_weight) and anchor_weight.dim() >= 2:
        anchor_weight = resample_time(anchor_weight, pos)
    if targets is not None:
        targets = replace(targets, joints=resample_time(targets.joints, pos), weight=resample_time(targets.weight, pos))
    work_init = None if init is None else resample_motion(replace(init, fps=fps), cfg.fps, len(pos))
    work = fit(resample_keypoints(kp, cfg.fps), cam, cfg, work_init, anchor_weight, generator, targets)
    return resample_motion(work, fps, kp.frames)


def place_on_ground(gv: Motion) -> Motion:
    """Gravity-view motion -> world motion with ground at 0 and contacts from its feet."""
    joints = gv.fk()[0]
    ground = estimate_ground(joints, None, gv.scales)
    contacts = motion_contacts(joints - _up(ground), gv.scales, gv.fps)
    ground = estimate_ground(joints, contacts, gv.scales)
    return replace(to_world(gv, ground), contacts=motion_contacts(joints - _up(ground), gv.scales, gv.fps))


def _up(y: Tensor) -> Tensor:
    """(B,) heights -> (B, 1, 1, 3) vertical offsets."""
    out = y.new_zeros(y.shape[0], 1, 1, 3)
    out[..., 1] = y[:, None, None]
    return out
