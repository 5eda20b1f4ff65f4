"""Reconstruction: 2D keypoint tracks -> 3D world motion by conditional masked inpainting.

keypoints -> canonical gravity-view rays with visibility -> (with a lifter in the checkpoint) the
lifter's root-relative joints of every frame, lightly smoothed in time, inside long unseen runs corrected
by its own error at their borders (``unseen_spans``), unseen legs moved towards those of visible frames
whose upper body matches (``leg_retrieval``) -> overlapping windows of every
track, all in one batch -> few-step DDIM from the noise-free start (the prior's deterministic answer;
optional reprojection guidance on the x0 estimate; with starting noise, several hypotheses per window,
the one closest to the lifter's joints where they are seen, else to the 2D, kept) -> blend overlaps ->
every joint moved most of the way to the lifter's (seen or not: the lifter infers hidden joints from
their context better than the prior's inpainting), the skeleton re-aimed
through them -> the root of frames without any detection put on the line between their neighbours'
-> a short robust refinement against the 2D (calibrated markers, the heels and toes trusted less,
keypoints without a canonical slot left out, bone scales estimated here, on every 2nd frame, its
changes spread to the frames between) anchored to those poses -> ground from foot contacts -> world
frame, ground at y = 0 -> where the hips or the legs are unseen for long, the root's depth pulled
towards the line between the run's neighbours, fading with the distance from them -> the root of long
runs of empty frames on the line between their neighbours' again -> (with a leg-completion network in
the checkpoint) legs unseen for long moved towards its members' answer from the 3D motion around them,
the further the more they agree (``leg_completion``). Without a lifter, hidden joints and empty frames'
poses come from the prior alone. Input at another frame rate is reconstructed at the prior's.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .camera import Camera
from .cleanup import plant_feet, unknown_runs
from .diffusion import as_generator
from .keypoint_formats import CANONICAL
from .keypoints import resample_keypoints
from .leg_retrieval import retrieve_legs
from .lifter import lift_mirrored
from .losses import fk_features, marker_directions
from .motion import FEATURE_DIM, Motion, interpolate_frames, resample_motion, same_rate, smooth_in_time
from .skeleton import NUM_JOINTS, SKELETON
from .unseen_spans import blinded, border_corrected
from .observations import CameraBatch, keypoints_to_rays
from .windows import blend_windows, split_windows, window_starts


@dataclass(frozen=True)
class ReconstructConfig:
    steps: int = 5                   # denoising steps when the caller gives none: the lifter and the
                                     # refinement decide most of the result. 5 against 10 on held-out
                                     # motion, hidden joints / WA mm: twelve 4 s segments 103.5 / 93.4 vs
                                     # 104.1 / 92.7, six 8 s 95.0 / 126.1 vs 95.9 / 131.5, twenty-two 2 s
                                     # 93.9 / 82.4 vs 94.8 / 82.8; the benchmark's 4 s cases 95.4 vs 95.0
                                     # (trained-on 77.3 vs 73.9); the 40 s clip's CLI 2.31 vs 2.49 s
    overlap: float = 0.25            # fraction of a window shared with the next
    guidance_scale: float = 0.0      # step size of the reprojection guidance on x0 (normalised units; the
                                     # gradient sums a window's keypoints, so useful steps are small: the
                                     # benchmark's 4 s held-out cases of one draw, 3e-4 / 1e-3 / 3e-3, legs
                                     # hidden hidden joints 88.9 / 88.8 / 87.7 against 88.4 off, clean WA
                                     # 65.4 / 65.7 / 66.4 against 65.4; 0.01 clean WA 81.4, 0.05 330.5)
    guidance_sigma: float = 0.02     # robust scale of the ray error (radians ~ pixels / focal)
    guidance_t_max: float = 0.8      # guide only below this diffusion time
    refine_root_iters: int = 30      # refinement: steps placing the prior's motion in depth
    refine_coarse_iters: int = 0     # > 0: first this many steps on everything at every 2nd keyframe
    refine_coarse_lr: float = 0.05   # (``fit.fit_coarse_to_fine``) with this Adam step, then
    refine_iters: int = 100          # steps on everything at all keyframes (both 0 = no refinement)
    refine_lr: float = 0.05          # with this one. Faster: coarse 80 + 30 at lr 0.01 (refining a 40 s
                                     # clip 1.2 instead of 2 s; held-out clips as accurate, trained-on and
                                     # synthetic 0.5-3 mm PA worse, frames missing WA worse)
    refine_pose_terms: bool = False  # the fit's hand-made pose terms (neutral pose, hinge limits, rotation
                                     # smoothness, upright pelvis) in the refinement too; off, the anchor to
                                     # the prior's poses stands in for them (12 held-out segments, 4 s,
                                     # refined at every 4th frame: PA within 0.6 mm, WA 67.5 -> 66.8 clean;
                                     # reconstructing the 40 s clip 0.1 s faster)
    refine_smoothness: float = 2.0   # the refinement's velocity and acceleration weights, times the fit's
                                     # (12 held-out segments, 4 s, against the fit's earlier weights: 2x
                                     # of those WA 67.8 -> 67.0 clean, 4x (this) 65.8, 8x 64.9 but 100.7
                                     # with the legs hidden; accel error 7.62 -> 7.28 -> 6.95 -> 6.66)
    refine_pose_smoothness: float = 12.0  # the refinement's weight on the joints' acceleration about the root
                                     # (``FitConfig.w_acc_pose``), times the fit's w_acc: the 2D's jitter
                                     # taken out of the poses, not out of the root's path, which WA needs
                                     # free (2 x w_acc more on every joint instead: the benchmark's 4 s
                                     # held-out cases, seeds 0-2, legs hidden WA 92.2-92.4, hidden joints
                                     # 95.8 -> 96.3-96.5). This, against 0: clean PA / WA 41.4 / 65.1
                                     # -> 41.4 / 65.0 mm, acceleration 7.07 -> 6.84; legs hidden hidden
                                     # joints 95.8 -> 95.2; frames missing PA 43.8 -> 43.4, accel 8.09 ->
                                     # 7.49; heavy noise PA / WA 46.0 / 74.5 -> 45.3 / 73.5 (docs/rounds.md)
    refine_anchor: float = 0.1       # weight keeping the refinement close to the prior's motion
    refine_foot_keypoints: float = 0.3   # the refinement's factor on the heel and toe keypoints' confidence
                                     # (``FitConfig.foot_keypoint_weight``): 2D sources put them on the
                                     # foot's surface, as the calibrated markers do, or on the ankle and
                                     # toe joints, and held to the markers at full weight those pull legs
                                     # and depth off. Benchmark's 4 s held-out cases, seeds 0-2, clean WA
                                     # at 0 / 0.1 / 0.3 / 0.5 / 1: keypoints on the joints 69.3 / 70.5 /
                                     # 74.1 / 78.0 / 86.8 mm, ours 66.8 / 65.7 / 64.8 / 64.5 / 66.0 (PA
                                     # 43.3 / 42.2 / 41.3 / 41.0 / 41.3); 0.3 against 1 with the legs
                                     # hidden WA 110.8 -> 104.0 and 91.0 -> 91.1, frames missing 89.5 ->
                                     # 78.5 and 70.3 -> 69.7 (docs/rounds.md)
    refine_unslotted_keypoints: float = 0.0  # the same for keypoints without a canonical slot, which no
                                     # calibration places and the prior and lifter never see (MediaPipe's
                                     # hands, mouth, inner and outer eyes; ``FitConfig.
                                     # unslotted_keypoint_weight``): the benchmark's 4 s held-out cases in
                                     # MediaPipe-33, seeds 0-2, at 1 / 0.3 / 0: clean PA / WA 47.1 / 76.8,
                                     # 41.8 / 69.7, 41.2 / 70.7 mm, legs hidden 54.1 / 114.3, 51.2 / 98.4,
                                     # 51.2 / 95.5; seeds 3-5 at 1 / 0: clean 44.4 / 73.2 -> 38.9 / 64.1
    refine_relinearise: int = 16     # > 0: the last stage's points from a first-order model of FK, rebuilt
                                     # at growing intervals of at most this many steps
                                     # (``linearised_refinement``; 14 rebuilds in 100 steps); 0: exact FK
                                     # at every step. Refines the 40 s clip in 0.62 instead of 1.36 s, as
                                     # accurate (benchmark's held-out 4 s cases, clean PA / WA 41.2 / 58.6
                                     # -> 40.9 / 58.2 mm, frames missing WA 64.2 -> 65.8, hidden joints
                                     # 107.2 -> 107.7)
    refine_sigma_m: float = 0.085    # the refinement's robust scale of the 2D residual (``FitConfig.sigma_m``;
                                     # 12 held-out segments, four scenarios: 0.06 / 0.085 / 0.12 m, mean PA
                                     # 47.3 / 47.2 / 48.0, WA 78.1 / 80.0 / 85.3, hidden joints 105.0 / 103.7
                                     # / 103.0, accel lowest at 0.12)
    refine_swap_ratio: float = 0.8   # > 0: frames whose 2D the poses explain better with left and right
                                     # traded are refined traded back (``fit.swapped_back``; the 2D's
                                     # swaps cost in the refinement, the lifter reads through them).
                                     # Benchmark's 4 s held-out cases, seeds 0-2, heavy noise: PA / WA
                                     # 48.7 / 77.8 -> 46.0 / 74.5 mm, accel 10.45 -> 8.98 (the swaps
                                     # undone by hand: 45.9 / 74.4, 8.89); no trade in 3663 keyframes of
                                     # 8 clips' other scenarios (docs/rounds.md)
    refine_stride: int = 2           # refine every 2nd frame (``FitConfig.stride``) and, with
    refine_keep_detail: bool = True  # keep_detail, spread the keyframes' corrections onto every frame of
                                     # the prior's motion (``FitConfig.keep_detail``), its own motion
                                     # between keyframes kept (interpolating the keyframes themselves lost
                                     # fast motion at 4: a running clip PA 77 at every frame, 80 at every
                                     # 2nd, 85 at every 4th). Corrections at every 3rd or 4th frame were
                                     # as accurate on average and refined 40 s 0.2-0.3 / 0.5 s faster, but
                                     # some clips' WA 10-40 mm worse (docs/rounds.md)
    bridge_min_frames: int = 8       # runs of at least this many frames without any detection get their
                                     # root on the line between their neighbours (``bridge_empty_frames``),
                                     # before the refinement and again after it (12 held-out 4 s segments,
                                     # the middle 1.5 s empty: WA 304 -> 208 mm before it, 206 -> 140 after
                                     # it too; in the benchmark's short bursts
                                     # mixed: 12 held-out segments WA 74.1 -> 72.6, its own 4 s cases
                                     # 64.2 -> 67.2 held-out and 59.6 -> 61.2 trained-on, so left alone)
    unseen_pull_s: float = 1.0       # > 0: where the hips' keypoints, or the knees' and ankles', are all
                                     # unseen for a run of at least bridge_min_frames, the refined root's
                                     # depth pulled towards the line between the run's neighbours,
                                     # exp(-d / this) of the way at d seconds from the nearer one
                                     # (``pull_depth_where_unseen``; the hips hidden with the legs, 4 s
                                     # held-out: WA 114.8 -> 101.9 mm; the legs alone, the benchmark's 4 s
                                     # draws of seeds 0 / 1 / 2: 79.2 / 93.2 / 85.1 -> 80.5 / 76.1 / 86.3,
                                     # with hip keypoints on the hip joints 106.4 -> 90.3)
    sample_noise: float = 0.0        # scale of the sampler's starting noise. 0: every window's DDIM path
                                     # starts from the noise-free point, so the prior gives its one
                                     # deterministic answer to the 2D (the first step's x0 is its mean
                                     # estimate) and the seed does not matter; 1: a draw, which the seed
                                     # decides. A draw's whole-clip path varies from seed to seed
                                     # (`walk_legs_hidden`, seeds 0-5: WA 58-170 mm; 0: 62.1); the
                                     # benchmark's 4 s held-out cases, seeds 0-2, against the mean of three
                                     # seeds' draws: WA clean 66.8 -> 65.9, legs hidden 93.0 -> 90.9
                                     # (hidden joints 95.9 -> 95.5), frames missing 71.5 -> 70.4
    hypotheses: int = 1              # samples per window (needs sample_noise > 0); of several, the one
                                     # closest to the lifter's joints is kept (without a lifter: that best
                                     # explains the 2D); 2 measured within 1-2 mm of 1, at twice the cost
    plant_feet: bool = False         # hold contact feet still by leg IK after everything else
    lift_mix: float = 0.85           # before refinement, move the prior's seen joints this far towards the
                                     # lifter's (0 = the prior alone, 1 = the lifter's where seen)
    lift_mix_hidden: float = 0.85    # the same for joints not seen (the lifter infers them from context;
                                     # measured better than the prior's inpainting, 131 vs 153 mm)
    lift_smooth: int = 2             # passes of a [1, 2, 1] / 4 temporal filter over the lifter's joints
                                     # (it regresses each frame: with missing keypoints it jitters)
    lift_mirror: bool = True         # average the lifter over the 2D and its mirror image (held-out
                                     # clips, 4 s: clean PA 45.4 -> 43.6, WA 76.7 -> 71.8 mm; hidden
                                     # joints 123.5 -> 124.9; WA with frames missing 107.1 -> 102.7)
    lift_border_frames: int = 3      # > 0: the lifter's joints in runs of at least lift_border_min_run
    lift_border_min_run: int = 8     # frames without their keypoints corrected by its own error at the
                                     # runs' borders, measured over this many frames (``unseen_spans``;
                                     # 4 s held-out, legs hidden: hidden joints 105.4 -> 95.0 mm; runs
                                     # of any length, 1: frames missing hidden joints 54.0 -> 63.6, WA
                                     # 65.8 -> 71.7: the short gaps' blind pass sees too little)
    retrieve_legs: bool = True       # the lifter's unseen leg joints moved towards the legs of the visible
                                     # frames whose upper body matches, a second or more away
                                     # (``leg_retrieval``: the clip's own repetitions; nine 4 s held-out
                                     # segments, legs hidden: hidden joints 101.4 -> 96.5 mm)
    lift_weight: float = 0.0         # refinement: pull towards the lifter's root-relative joints where
                                     # their keypoints are seen (per squared metre; 0 = off)
    leg_completion: float = 0.7      # with a leg-completion network in the checkpoint, how far the legs
                                     # unseen for lift_border_min_run frames or more move to its members'
                                     # mean where they agree, after the refinement (``leg_completion``;
                                     # 0 = off); less where they disagree:
    leg_completion_spread: float = 0.06  # metres of the members' spread at which they move half as far.
                                     # Held-out legs hidden, hidden joints mm (docs/rounds.md, 2026-12-25,
                                     # sixth; off / one network at 0.3 for every joint / this): the
                                     # benchmark's held-out 4 s cases of seeds 0-2 96.4 / 91.8 / 86.6,
                                     # nine 4 s segments 96.5 / 87.8 / 85.9, twenty-one 2 s 88.9 / 85.1 /
                                     # 84.5, the benchmark's six draws 94.2 / 93.5 / 90.0


def observation_rays(kp_canon: Tensor, camera: Camera) -> tuple[Tensor, Tensor]:
    """(P, T, 25, 3) canonical pixels + confidence -> rays (P, T, 25, 3), vis (P, T, 25)."""
    P = kp_canon.shape[0]
    cams = CameraBatch.from_cameras([camera] * P)
    return keypoints_to_rays(kp_canon, cams)


def robust_ray_errors(x: Tensor, rays: Tensor, vis: Tensor, scales: Tensor, sigma: float) -> Tensor:
    """Confidence-weighted Geman-McClure error between predicted marker directions and observed rays.
    x (B, T, D) denormalised features, rays (B, T, 25, 3), vis (B, T, 25), scales (B, 4) -> (B,) sums."""
    pos, glob, _ = fk_features(x, scales)
    e2 = (marker_directions(pos, glob) - rays).square().sum(-1)                   # (B, T, 25)
    return (vis * e2 / (e2 + sigma ** 2)).flatten(1).sum(1)


def robust_ray_loss(x: Tensor, rays: Tensor, vis: Tensor, scales: Tensor, sigma: float) -> Tensor:
    """``robust_ray_errors`` summed over the batch: a scalar."""
    return robust_ray_errors(x, rays, vis, scales, sigma).sum()


def _guidance(prior, rays: Tensor, vis: Tensor, cfg: ReconstructConfig):
    from .diffusion import with_x0_guidance
    scales = torch.ones(rays.shape[0], 4, device=rays.device)
    loss = lambda xn: robust_ray_loss(prior.stats.denormalize(xn), rays, vis, scales, cfg.guidance_sigma)  # noqa: E731
    return lambda den: with_x0_guidance(den, loss, cfg.guidance_scale, t_max=cfg.guidance_t_max)


def target_distances(x: Tensor, targets) -> Tensor:
    """Visibility-weighted squared distance of the root-relative joints of features x (B, T, D) to
    ``fit.JointTargets`` of the same windows (joints (B, T, 22, 3)). -> (B,) sums, squared metres."""
    from .fit import joint_target_errors
    return joint_target_errors(fk_features(x, torch.ones(x.shape[0], 4))[0], targets).flatten(1).sum(1)


def prior_motion(prior, rays: Tensor, vis: Tensor, steps: int, seed: int | torch.Generator, cfg: ReconstructConfig,
                 targets=None) -> Tensor:
    """Windows of every track in one batch, denoised and blended. rays (P, T, 25, 3), vis (P, T, 25)
    -> features (P, T, D) in the gravity-view frame. Of ``cfg.hypotheses`` samples per window the one
    closest to ``targets`` (``fit.JointTargets`` of the whole tracks, e.g. the lifter's) is kept, or
    without targets the one with the lowest robust ray error."""
    P, T = vis.shape[:2]
    W = prior.window
    starts = window_starts(T, W, max(1, round(W * (1 - cfg.overlap))))
    H = max(1, cfg.hypotheses)
    if H > 1 and cfg.sample_noise <= 0:
        raise ValueError("reconstruct: hypotheses > 1 needs sample_noise > 0 (without noise every sample is the same)")
    r = split_windows(rays, starts, W).repeat_interleave(H, 0)                     # (P*N*H, W, 25, 3)
    v = split_windows(vis, starts, W).repeat_interleave(H, 0)
    zeros = torch.zeros(r.shape[0], W, FEATURE_DIM)
    guide = _guidance(prior, r.to(prior.device), v.to(prior.device), cfg) if cfg.guidance_scale > 0 else None
    y = prior.denoise_windows(r, v, zeros, zeros.bool(), steps, as_generator(seed), guide, cfg.sample_noise).cpu()
    if H > 1:
        if targets is None:
            err = robust_ray_errors(y, r, v, torch.ones(y.shape[0], 4), cfg.guidance_sigma)
        else:
            win = lambda a: split_windows(a, starts, W).repeat_interleave(H, 0)  # noqa: E731
            err = target_distances(y, replace(targets, joints=win(targets.joints), weight=win(targets.weight)))
        err = err.reshape(-1, H)
        y = y.reshape(-1, H, W, FEATURE_DIM)[torch.arange(err.shape[0]), err.argmin(1)]   # (P*N, W, D)
    return blend_windows(y, starts, T, W)


def joint_visibility(vis: Tensor) -> Tensor:
    """How well each joint is seen: the best visibility of the canonical keypoints on it or on its
    children (a hip is seen through its knee), else the frame's mean. (..., 25) -> (..., 22)."""
    A = torch.zeros(NUM_JOINTS, len(CANONICAL.joints), dtype=vis.dtype)
    for k, j in enumerate(CANONICAL.joints):
        A[j, k] = 1
        if j > 0:
            A[SKELETON.parents[j], k] = 1
    best = (vis[..., None, :] * A).amax(-1)                                      # (..., 22)
    return torch.where(A.sum(-1) > 0, best, vis.mean(-1, keepdim=True).expand_as(best))


def lift_targets(prior, rays: Tensor, vis: Tensor, seen: Tensor, cfg: ReconstructConfig):
    """The lifter's root-relative joints for every frame of every track, weighted by how well each
    joint is seen (``fit.JointTargets`` with scale ``cfg.lift_weight``); None without a lifter.
    rays (P, T, 25, 3), vis (P, T, 25), seen (P, T, 22) from ``joint_visibility``."""
    from .fit import JointTargets
    if prior.lifter is None:
        return None
    joints = lifted_joints(prior.lifter, rays, vis, cfg)                           # (P, T, 22, 3)
    if cfg.lift_border_frames > 0:
        n, ring = cfg.lift_border_min_run, cfg.lift_border_frames
        vis_blind = blinded(vis, n, ring)
        if not torch.equal(vis_blind, vis):
            seen_blind = joint_visibility(vis_blind.clamp(0, 1)) > 0
            blind = lifted_joints(prior.lifter, rays, vis_blind, cfg)
            joints = border_corrected(joints, blind, seen > 0, seen_blind, n, ring)
    if cfg.retrieve_legs:
        joints = torch.stack([retrieve_legs(joints[p], seen[p], prior.fps) for p in range(joints.shape[0])])
    return JointTargets(joints, seen, cfg.lift_weight)


def lifted_joints(lifter, rays: Tensor, vis: Tensor, cfg: ReconstructConfig) -> Tensor:
    """The lifter's root-relative joints (mirror-averaged and smoothed as ``cfg`` says), on the CPU.
    rays (P, T, 25, 3), vis (P, T, 25) -> (P, T, 22, 3)."""
    dev = next(lifter.parameters()).device
    with torch.no_grad():
        r, v = rays.to(dev), vis.to(dev)
        joints = (lift_mirrored(lifter, r, v) if cfg.lift_mirror else lifter(r, v)).cpu()
    return smooth_in_time(joints, cfg.lift_smooth) if cfg.lift_smooth > 0 else joints


def blend_with_targets(motion: Motion, targets, mix: float, mix_hidden: float = 0.0) -> Motion:
    """The motion's poses moved towards ``targets`` (``fit.JointTargets``): each root-relative joint goes
    ``mix * weight + mix_hidden * (1 - weight)`` of the way to its target, then the skeleton is
    re-aimed through the moved joints top-down (``bvh.solve_rotations``: the smallest change of each
    bone's rotation, twists kept), so bone lengths stay. The root position stays; the root orientation is
    re-aimed through the moved hips and spine like any joint (8 benchmark clips: PA 39.4 -> 38.0 mm clean,
    50.5 -> 48.8 with frames missing). Gravity-view motion in, gravity-view motion out."""
    from .bvh import reaimed_rotations
    pos, glob = motion.fk()                                                      # (P, T, 22, 3), (P, T, 22, 3, 3)
    seen = targets.weight.to(pos)
    w = (mix * seen + mix_hidden * (1 - seen))[..., None]
    goal = pos[..., :1, :] + w * targets.joints.to(pos) + (1 - w) * (pos - pos[..., :1, :])
    return replace(motion, rot=reaimed_rotations(goal, glob, motion.scales).to(motion.rot.dtype))


def bridge_empty_frames(motion: Motion, seen: Tensor, min_frames: int = 1) -> Motion:
    """Root positions of the frames without any detection, seen (P, T) False, moved onto the straight
    line between the nearest frames with some (each track alone; a track seen nowhere or everywhere is
    left as it is); only runs of at least ``min_frames`` empty frames. Where nothing is seen for long the
    prior's root wanders in depth and direction; its poses and root orientation stay (12 held-out 4 s
    segments with the middle 1.5 s empty: WA-MPJPE 304 -> 208 mm, the fit's 263)."""
    root = motion.root_pos.clone()
    for p in range(motion.batch):
        idx = torch.nonzero(seen[p]).flatten()
        if 0 < len(idx) < motion.frames:
            line = interpolate_frames(root[p:p + 1, idx], idx, motion.frames)[0]          # (T, 3)
            for a, b in unknown_runs(seen[p]):
                if b - a >= min_frames:
                    root[p, a:b] = line[a:b]
    return replace(motion, root_pos=root)


HIP_KEYPOINTS = tuple(CANONICAL.names.index(n) for n in ("MidHip", "RHip", "LHip"))
LEG_KEYPOINTS = tuple(CANONICAL.names.index(n) for n in ("RKnee", "LKnee", "RAnkle", "LAnkle"))


def lower_body_seen(vis: Tensor) -> Tensor:
    """Frames where the 2D shows the body's length: some hip keypoint and some knee or ankle keypoint
    seen. vis (P, T, 25) -> (P, T) bool."""
    return (vis[..., list(HIP_KEYPOINTS)] > 0).any(-1) & (vis[..., list(LEG_KEYPOINTS)] > 0).any(-1)


def pull_depth_where_unseen(motion: Motion, seen: Tensor, min_frames: int, tau: float) -> Motion:
    """Where the hips or the legs are unseen, seen (P, T) False (``lower_body_seen``), for a run of at
    least ``min_frames`` frames, the 2D tells the body's distance only through the upper body's size,
    and the refinement misplaces it: too far with the hips hidden (hips and legs hidden for 1.6 s: two
    held-out walks up to 0.23 and 0.12 m too far inside the span, and the whole clip's WA pays), and by
    where the 2D source puts its hip keypoints with only the legs hidden (on the joints or, like ours,
    above them: the torso's length in 2D differs by 5 cm).
    The root's depth z (the camera looks along +z from the vertical axis through the origin) is pulled
    towards the log-linear line between the run's neighbouring frames, ``exp(-d / tau)`` of the way at
    d frames from the nearer neighbour (a run at a clip's end has one); x scales with z, the height
    stays (the feet keep the ground). A line is a poor guess deep into a long span, hence the fading.
    World or gravity-view motion in, the same out."""
    root = motion.root_pos.clone()
    T = motion.frames
    for p in range(motion.batch):
        idx = torch.nonzero(seen[p]).flatten()
        if not 0 < len(idx) < T:
            continue
        logz = root[p, :, 2].clamp(min=1e-3).log()                               # (T,)
        line = interpolate_frames(logz[None, idx, None], idx, T)[0, :, 0]          # ends held at a clip's ends
        for a, b in unknown_runs(seen[p]):
            if b - a < min_frames:
                continue
            t = torch.arange(a, b, dtype=root.dtype)
            near = [t - a + 1] if a > 0 else []                                     # frames from each neighbour
            near += [b - t] if b < T else []
            w = torch.stack([torch.exp(-d / tau) for d in near]).amax(0)
            k = torch.exp(w * (line[a:b] - logz[a:b]))
            root[p, a:b, 0] *= k
            root[p, a:b, 2] *= k
    return replace(motion, root_pos=root)


def complete_unseen_legs(motion: Motion, net, seen: Tensor, cfg: ReconstructConfig) -> Motion:
    """The legs unseen for long moved towards the leg-completion network's (``leg_completion.
    completed_legs``), the skeleton re-aimed through them (``bvh.reaimed_rotations``: bone lengths
    stay; the other joints' positions do not move). seen (P, T, 22) from ``joint_visibility``."""
    from .bvh import reaimed_rotations
    from .leg_completion import LegCompletionApply, completed_legs
    apply = LegCompletionApply(weight=cfg.leg_completion, spread=cfg.leg_completion_spread,
                               min_run=cfg.lift_border_min_run)
    pos, glob = motion.fk()                                                      # (P, T, 22, 3)
    goal = torch.stack([completed_legs(net, pos[p], seen[p], motion.fps, apply) for p in range(motion.batch)])
    if torch.equal(goal, pos):
        return motion
    return replace(motion, rot=reaimed_rotations(goal, glob, motion.scales).to(motion.rot.dtype))


def refine_fit_config(cfg: ReconstructConfig):
    """The fit baseline's ``FitConfig`` as the refinement runs it (``refine``): ``cfg``'s refine_* settings."""
    from .fit import FitConfig
    base = FitConfig()
    fit_cfg = replace(base, iterations=(cfg.refine_root_iters, cfg.refine_iters), lr=(base.lr[0], cfg.refine_lr),
                      coarse_iterations=cfg.refine_coarse_iters, coarse_lr=cfg.refine_coarse_lr,
                      stride=cfg.refine_stride, keep_detail=cfg.refine_keep_detail, sigma_m=cfg.refine_sigma_m,
                      relinearise=cfg.refine_relinearise, swap_ratio=cfg.refine_swap_ratio,
                      w_vel=base.w_vel * cfg.refine_smoothness, w_acc=base.w_acc * cfg.refine_smoothness,
                      w_acc_pose=base.w_acc * cfg.refine_pose_smoothness,
                      foot_keypoint_weight=cfg.refine_foot_keypoints,
                      unslotted_keypoint_weight=cfg.refine_unslotted_keypoints)
    if not cfg.refine_pose_terms:
        fit_cfg = replace(fit_cfg, w_pose=0.0, w_limits=0.0, w_rot_smooth=0.0, w_upright=0.0)
    return fit_cfg


def refine(motion_gv: Motion, keypoints, camera: Camera, cfg: ReconstructConfig, targets=None) -> Motion:
    """The prior's motion refined against the 2D by the fit baseline's robust objective, anchored to
    the prior's output (this is where the bone scales are estimated) and, given ``targets``
    (``fit.JointTargets``), pulled towards those joints. Returns a world-frame motion."""
    from .fit import fit
    return fit(keypoints, camera, refine_fit_config(cfg), init=motion_gv, anchor_weight=cfg.refine_anchor,
               targets=targets)


def reconstruct(prior, keypoints, camera: Camera, steps: int | None = None, seed: int | torch.Generator = 0,
                cfg: ReconstructConfig = ReconstructConfig()) -> Motion:
    """Keypoints (P tracks) -> Motion batch of P in the world frame (ground y = 0, camera at
    (0, camera_height, 0)), at the input's fps. ``steps`` None: ``cfg.steps``. Input at another frame
    rate than the prior's is reconstructed at the prior's (the prior and the lifter know motion at the
    speed they learnt it; 12 held-out segments at 60 fps: WA 170 mm without this) and resampled back."""
    steps = cfg.steps if steps is None else steps                               # 0 is refused by the sampler
    fps = float(keypoints.fps or 30.0)
    if keypoints.frames > 1 and not same_rate(fps, prior.fps):
        work = reconstruct(prior, resample_keypoints(keypoints, prior.fps), camera, steps, seed, cfg)
        return resample_motion(work, fps, keypoints.frames)
    rays, vis = observation_rays(keypoints.canonical().float(), camera)
    seen = joint_visibility(vis.clamp(0, 1))                                     # (P, T, 22)
    targets = lift_targets(prior, rays, vis, seen, cfg)
    motion = Motion.from_features(prior_motion(prior, rays, vis, steps, seed, cfg, targets), fps=fps)
    if targets is not None and (cfg.lift_mix > 0 or cfg.lift_mix_hidden > 0):
        motion = blend_with_targets(motion, targets, cfg.lift_mix, cfg.lift_mix_hidden)
    detected = (vis > 0).any(-1)                                                 # (P, T)
    motion = bridge_empty_frames(motion, detected, cfg.bridge_min_frames)
    if cfg.refine_iters > 0 or cfg.refine_coarse_iters > 0:
        motion = refine(motion, keypoints, camera, cfg, targets if cfg.lift_weight > 0 else None)
        if cfg.unseen_pull_s > 0:
            motion = pull_depth_where_unseen(motion, lower_body_seen(vis), cfg.bridge_min_frames,
                                             cfg.unseen_pull_s * fps)
        # with nothing to fit in empty frames the refinement moves their root off the line again
        # (its smoothness and the corrections spread from the keyframes around them): put it back
        motion = bridge_empty_frames(motion, detected, cfg.bridge_min_frames)
        if prior.legs is not None and cfg.leg_completion > 0:
            motion = complete_unseen_legs(motion, prior.legs, seen, cfg)
    else:
        from .fit import place_on_ground
        motion = place_on_ground(motion)
    return plant_feet(motion) if cfg.plant_feet else motion
