"""Camera pitch from the 2D alone: the line the feet walk on.

Seen through a camera assumed level that in truth looks down by p, the whole scene is turned by p about
the camera's x axis, so a flat ground that a person crosses in depth comes out as a slope: height
y = a + tan(e) z in the assumed gravity-view frame, e the pitch error. Each frame's lowest foot
keypoint is put at the person's depth (``fit.initial_root``: the 2D body size), a robust line is
fitted to those heights over depth, the pitch corrected by its angle, and that repeated (the feet's
positions depend on the pitch). Roll is taken as given.

This needs the feet to travel in depth on one flat floor (a walk or a run that is not only across the
image). It cannot tell a pitched camera from a person walking up a slope or onto a platform (on the
shared clips' climbing and dance segments about one accepted estimate in four was 4 to 54 degrees
off), so it is opt-in (``seqprior-infer --pitch auto``; level stays the default) and answers None where
the evidence is weak: too little travel in depth, no one floor, an uncertain slope, an implausible
angle. A camera roll it cannot see: along a straight path a tilt across the image and one in depth
are one slope.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from .camera import Camera
from .fit import initial_root
from .keypoint_formats import CANONICAL, load_format
from .keypoints import Keypoints

FOOT_KEYPOINTS = tuple(CANONICAL.index(n) for n in ("LAnkle", "RAnkle", "LHeel", "RHeel", "LBigToe", "RBigToe",
                                                    "LSmallToe", "RSmallToe"))


@dataclass(frozen=True)
class PitchConfig:
    iterations: int = 3              # line fits (>= 1), each at the pitch the one before gave
    sigma_m: float = 0.05            # robust (Geman-McClure) scale of the foot heights about the line
    min_depth_span: float = 1.0      # metres of depth the lowest foot must cover (5th to 95th percentile)
    min_frames: int = 10             # frames with a foot keypoint and a depth
    max_se_deg: float = 1.5          # standard error of the slope's angle above which the answer is None
    on_line_m: float = 0.10          # a lowest foot this close to the line counts as on the floor, and
    min_on_line: float = 0.8         # fewer of the frames' than this means no one floor (climbing, steps)
    max_abs_deg: float = 35.0        # a larger pitch is taken for a slope or a climb, not a camera


@dataclass(frozen=True)
class PitchEstimate:
    pitch: float                     # radians, > 0 looks up (``Camera.pitch``)
    se: float                        # standard error of the last line's angle, radians
    depth_span: float                # metres of depth the feet covered
    frames: int                      # frames the line was fitted to
    on_line: float                   # share of them whose lowest foot is within ``on_line_m`` of it


def lowest_feet(kp: Keypoints, camera: Camera) -> tuple[Tensor, Tensor]:
    """Each frame's lowest foot keypoint placed at the person's depth from its 2D size, in the camera's
    gravity-view frame. Returns points (P, T, 3) and valid (P, T) (a foot keypoint and a torso seen)."""
    can = kp.canonical().float()                                                  # (P, T, 25, 3)
    root, valid = initial_root(kp.data.float(), load_format(kp.format), camera)   # (P, T, 3), (P, T)
    forward = camera.R_c2w(torch.float32)[:, 2]                                   # optical axis in the world
    depth = root @ forward                                                        # (P, T)
    feet = can[..., FOOT_KEYPOINTS, :]                                            # (P, T, F, 3)
    ray = camera.rays(feet[..., :2])                                              # (P, T, F, 3)
    pts = ray * (depth[..., None] / (ray @ forward).clamp(min=1e-3))[..., None]
    seen = feet[..., 2] > 0
    height = torch.where(seen, pts[..., 1], torch.full_like(pts[..., 1], float("inf")))
    low = height.argmin(-1)                                                       # (P, T)
    point = torch.gather(pts, -2, low[..., None, None].expand(*low.shape, 1, 3))[..., 0, :]
    return point, valid & seen.any(-1)


def robust_line(z: Tensor, y: Tensor, sigma: float, iterations: int = 10) -> tuple[float, float, float]:
    """y = a + b z by iteratively reweighted least squares (Geman-McClure weights, scale ``sigma``).
    z, y: (N,) -> (a, b, standard error of b)."""
    A = torch.stack([torch.ones_like(z), z], -1).double()                         # (N, 2)
    y = y.double()
    w = torch.ones_like(y)
    for _ in range(iterations):
        sw = w.sqrt()[:, None]
        sol = torch.linalg.lstsq(A * sw, y[:, None] * sw).solution[:, 0]
        r = y - A @ sol
        w = 1.0 / (1.0 + (r / sigma) ** 2) ** 2
    var = float((w * r ** 2).sum() / w.sum().clamp(min=1e-9))
    cov = torch.linalg.pinv((A * w[:, None]).T @ A) * var
    return float(sol[0]), float(sol[1]), float(cov[1, 1].clamp(min=0)) ** 0.5


def estimate_pitch(kp: Keypoints, camera: Camera, cfg: PitchConfig = PitchConfig()) -> PitchEstimate | None:
    """The camera pitch that makes the feet of every track walk on one level line, starting from
    ``camera.pitch``; None where the 2D does not tell it (see the module docstring)."""
    pitch = camera.pitch
    for _ in range(max(cfg.iterations, 1)):
        points, valid = lowest_feet(kp, replace(camera, pitch=pitch))
        p = points[valid]                                                         # (N, 3)
        if len(p) < cfg.min_frames:
            return None
        lo, hi = torch.quantile(p[:, 2], torch.tensor([0.05, 0.95]))
        span = float(hi - lo)
        if span < cfg.min_depth_span:
            return None
        a, slope, se_slope = robust_line(p[:, 2], p[:, 1], cfg.sigma_m)
        pitch -= math.atan(slope)
        se = se_slope / (1 + slope ** 2)
    on_line = float(((p[:, 1] - a - slope * p[:, 2]).abs() < cfg.on_line_m).float().mean())
    if se > math.radians(cfg.max_se_deg) or abs(pitch) > math.radians(cfg.max_abs_deg) or on_line < cfg.min_on_line:
        return None
    return PitchEstimate(pitch, se, span, len(p), on_line)


def with_estimated_pitch(kp: Keypoints, camera: Camera) -> tuple[Camera, PitchEstimate | None]:
    """What ``seqprior-infer --pitch auto`` does: ``camera`` made level, then given the pitch that
    ``estimate_pitch`` finds from there, or left level where it refuses. Returns the camera and the
    estimate (None: refused)."""
    level = replace(camera, pitch=0.0)
    est = estimate_pitch(kp, level)
    return (level if est is None else replace(level, pitch=est.pitch)), est
