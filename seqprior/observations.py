"""Virtual observations of a motion: camera placement, projection of keypoint markers and
detector-like corruption.

Keypoint tensors here are ``kp (B, T, K, 3)``: x, y in pixels and a confidence; confidence 0 means
missing and its x = y = 0. Corruption primitives are pure functions with explicit parameters (scalars
or per-sample ``(B,)`` tensors) and all randomness drawn from the ``torch.Generator`` passed in, so the
benchmark can call them with fixed settings and training with random ones.
Camera conventions are ``seqprior.camera.Camera``'s: gravity-view world frame (camera at the origin,
Y up, +Z the view direction on the ground), OpenCV camera axes, pitch > 0 looks up.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Sequence

import torch
from torch import Tensor

from .camera import Camera
from .keypoint_formats import CANONICAL, KeypointFormat, canonical_mask, load_format, marker_positions
from .keypoints import MIN_CONFIDENCE
from .motion import Motion
from .rotations import axis_rotation, yaw_matrix
from .skeleton import JOINT_NAMES, SKELETON, rest_joints

# ----------------------------------------------------------------------------------------------
# cameras


@dataclass
class CameraBatch:
    """B static pinhole cameras in their gravity-view frames. All fields (B,) tensors; pitch, roll
    in radians; ``ground_y`` the ground height in the gravity-view frame (-camera height) when known."""
    focal: Tensor
    cx: Tensor
    cy: Tensor
    width: Tensor
    height: Tensor
    pitch: Tensor
    roll: Tensor
    ground_y: Tensor | None = None

    @property
    def batch(self) -> int:
        return self.focal.shape[0]

    @classmethod
    def from_cameras(cls, cams: Sequence[Camera], dtype=torch.float32, device=None) -> "CameraBatch":
        t = lambda name: torch.tensor([float(getattr(c, name)) for c in cams], dtype=dtype, device=device)  # noqa: E731
        return cls(*(t(n) for n in ("focal", "cx", "cy", "width", "height", "pitch", "roll")))

    def camera(self, i: int) -> Camera:
        """The i-th camera as a ``Camera``."""
        return Camera(int(self.width[i]), int(self.height[i]), float(self.focal[i]), float(self.cx[i]),
                      float(self.cy[i]), float(self.pitch[i]), float(self.roll[i]))

    def __getitem__(self, idx) -> "CameraBatch":
        return CameraBatch(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name)[idx]
                              for f in fields(self)})

    def to(self, device) -> "CameraBatch":
        return CameraBatch(**{f.name: None if getattr(self, f.name) is None else getattr(self, f.name).to(device)
                              for f in fields(self)})

    def R_c2w(self) -> Tensor:
        """(B, 3, 3) camera-to-world rotations: Rx(-pitch) @ diag(-1, -1, 1) @ Rz(roll)."""
        flip = torch.diag(self.focal.new_tensor([-1.0, -1.0, 1.0]))
        return axis_rotation("X", -self.pitch) @ flip @ axis_rotation("Z", self.roll)

    def project(self, X: Tensor, min_depth: float = 1e-3) -> tuple[Tensor, Tensor]:
        """World points X (B, ..., 3) -> pixels uv (B, ..., 2), camera depth (B, ...)."""
        B = X.shape[0]
        Xc = (X.reshape(B, -1, 3) @ self.R_c2w()).reshape(X.shape)      # row-vector form of R^T X
        z = Xc[..., 2]
        zc = z.clamp(min=min_depth)
        view = (B,) + (1,) * (X.dim() - 2)
        f, cx, cy = self.focal.view(view), self.cx.view(view), self.cy.view(view)
        return torch.stack([f * Xc[..., 0] / zc + cx, f * Xc[..., 1] / zc + cy], -1), z

    def rays(self, uv: Tensor) -> Tensor:
        """Pixels uv (B, ..., 2) -> unit viewing rays in the world frame (B, ..., 3)."""
        B = uv.shape[0]
        view = (B,) + (1,) * (uv.dim() - 2)
        f, cx, cy = self.focal.view(view), self.cx.view(view), self.cy.view(view)
        xc = torch.stack([(uv[..., 0] - cx) / f, (uv[..., 1] - cy) / f, torch.ones_like(uv[..., 0])], -1)
        rw = xc.reshape(B, -1, 3) @ self.R_c2w().transpose(-1, -2)
        return torch.nn.functional.normalize(rw, dim=-1).reshape(xc.shape)


@dataclass(frozen=True)
class CameraConfig:
    image_sizes: tuple[tuple[int, int], ...] = ((1920, 1080), (1280, 720), (1080, 1920), (640, 480))
    focal_range: tuple[float, float] = (0.6, 1.6)        # focal / image diagonal
    height_range: tuple[float, float] = (0.5, 2.5)       # camera centre above the ground, metres
    pitch_range: tuple[float, float] = (-30.0, 10.0)     # degrees, pitch > 0 looks up
    pitch_jitter: float = 4.0                            # degrees around the pitch that centres the aim point
    roll_range: float = 3.0                              # degrees, +-
    aim_offset: tuple[float, float] = (0.3, 0.15)        # std of the aim point offset: horizontal, vertical (m)
    fit_range: tuple[float, float] = (0.75, 1.4)          # distance / distance that just fits; < 1 cuts the person
    min_distance: float = 1.2                            # metres from the camera to the nearest pelvis position
    max_distance: float = 15.0


def _uniform(lo: float, hi: float, n: int, g: torch.Generator) -> Tensor:
    return lo + (hi - lo) * torch.rand(n, generator=g)


def _body_height(scales: Tensor) -> Tensor:
    """(B, 4) bone scales -> (B,) standing height in metres (soles to the top of the head)."""
    y = rest_joints(scales)[..., 1]
    return y.amax(-1) - y.amin(-1) + SKELETON.sole_height + SKELETON.head_top * scales[:, 0]


def _sample_intrinsics(B: int, cfg: CameraConfig, g: torch.Generator) -> tuple[Tensor, Tensor, Tensor]:
    """Image width (B,), height (B,), focal (B,) in pixels."""
    sizes = torch.tensor(cfg.image_sizes, dtype=torch.float32)
    wh = sizes[torch.randint(len(cfg.image_sizes), (B,), generator=g)]
    focal = _uniform(*cfg.focal_range, B, g) * wh.norm(dim=-1)
    return wh[:, 0], wh[:, 1], focal


def sample_cameras(motion: Motion, cfg: CameraConfig, generator: torch.Generator) -> tuple[Motion, CameraBatch]:
    """Place one static camera per motion and express the motion in that camera's gravity-view frame.

    motion: a batch in a ground frame (ground y = 0, Y up). The camera looks at the window's mean pelvis
    position plus a random offset from a random direction, at a distance where the whole window just
    fits in the image times a random factor (some windows leave the image). Returns the motion with
    ``X_gv = R_yaw^T (X - c)`` applied to positions and the root rotation, and the cameras, whose
    ``ground_y`` = -camera height.
    """
    g, B = generator, motion.batch
    width, height, focal = _sample_intrinsics(B, cfg, g)
    cam_h = _uniform(*cfg.height_range, B, g)
    yaw = _uniform(-math.pi, math.pi, B, g)
    pelvis = motion.root_pos.float()                                          # (B, T, 3)
    aim = pelvis.mean(1)
    aim = aim + torch.randn(B, 3, generator=g) * aim.new_tensor(cfg.aim_offset)[[0, 1, 0]]
    # distance: the body height must fit vertically, the pelvis path (plus arms) horizontally
    spread = (pelvis - aim[:, None])[..., [0, 2]].norm(dim=-1).amax(1)        # (B,)
    body = _body_height(motion.scales.float())
    tan_v, tan_h = 0.5 * height / focal, 0.5 * width / focal               # tangents of the half fields of view
    d_fit = torch.maximum(0.55 * body / tan_v, (spread + 0.45 * body) / tan_h)
    dist = (d_fit * _uniform(*cfg.fit_range, B, g)).clamp(max=cfg.max_distance)
    dist = torch.maximum(dist, spread + cfg.min_distance)
    forward = torch.stack([torch.sin(yaw), torch.zeros_like(yaw), torch.cos(yaw)], -1)
    centre = aim - dist[:, None] * forward
    centre[:, 1] = cam_h
    # pitch that centres the aim point, jittered and clipped to the configured range
    pitch = torch.atan2(aim[:, 1] - cam_h, dist) + torch.randn(B, generator=g) * math.radians(cfg.pitch_jitter)
    pitch = pitch.clamp(*(math.radians(p) for p in cfg.pitch_range))
    roll = _uniform(-cfg.roll_range, cfg.roll_range, B, g) * (math.pi / 180)
    cams = CameraBatch(focal, width / 2, height / 2, width, height, pitch, roll, ground_y=-cam_h)
    return to_gravity_view(motion, centre, yaw), cams


def to_gravity_view(motion: Motion, centre: Tensor, yaw: Tensor) -> Motion:
    """Ground-frame motions -> the gravity-view frame of a camera at centre (B, 3) whose view
    direction on the ground is R_yaw @ +Z, yaw (B,): ``X_gv = R_yaw^T (X - c)``, root rotation too."""
    R = yaw_matrix(yaw).to(motion.root_pos)                                  # (B, 3, 3) gv -> ground
    root = (motion.root_pos - centre[:, None].to(motion.root_pos)) @ R        # row form of R^T (X - c)
    rot = motion.rot.clone()
    rot[:, :, 0] = R.transpose(-1, -2)[:, None] @ motion.rot[:, :, 0]
    return replace(motion, root_pos=root, rot=rot)


# ----------------------------------------------------------------------------------------------
# keypoint groups and per-keypoint properties

# named sets of skeleton joints; a format's keypoints belong to a group through the joint they ride on
JOINT_GROUPS: dict[str, tuple[str, ...]] = {
    "legs": ("left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot"),
    "lower_body": ("pelvis", "left_knee", "right_knee", "left_ankle", "right_ankle", "left_foot", "right_foot"),
    "left_leg": ("left_knee", "left_ankle", "left_foot"),
    "right_leg": ("right_knee", "right_ankle", "right_foot"),
    "left_arm": ("left_elbow", "left_wrist"),
    "right_arm": ("right_elbow", "right_wrist"),
    "head": ("head",),
}

# typical detector confidence by the joint a keypoint rides on: torso high, extremities low
_JOINT_CONFIDENCE = {"head": 0.85, "left_elbow": 0.78, "right_elbow": 0.78, "left_knee": 0.78,
                     "right_knee": 0.78, "left_wrist": 0.62, "right_wrist": 0.62, "left_ankle": 0.68,
                     "right_ankle": 0.68, "left_foot": 0.55, "right_foot": 0.55}


def keypoint_group(fmt: KeypointFormat, group: str | Sequence[str]) -> list[int]:
    """Indices of ``fmt``'s keypoints riding on the joints of a named group (see ``JOINT_GROUPS``)
    or on an explicit list of joint names."""
    joints = JOINT_GROUPS[group] if isinstance(group, str) else tuple(group)
    unknown = set(joints) - set(JOINT_NAMES)
    if unknown:
        raise ValueError(f"observations.py: unknown joint names {sorted(unknown)}")
    ids = {JOINT_NAMES.index(j) for j in joints}
    return [k for k, j in enumerate(fmt.joints) if j in ids]


def base_confidence(fmt: KeypointFormat) -> Tensor:
    """(K,) typical confidence of each keypoint of ``fmt``."""
    return torch.tensor([_JOINT_CONFIDENCE.get(JOINT_NAMES[j], 0.92) for j in fmt.joints])


def _per_sample(x: float | Tensor, B: int) -> Tensor:
    """A scalar or (B,) parameter -> (B,) float tensor."""
    x = torch.as_tensor(x, dtype=torch.float32)
    return x.expand(B) if x.dim() == 0 else x


def _missing(kp: Tensor, mask: Tensor) -> Tensor:
    """Set keypoints where mask (B, T, K) is True to missing (all three channels 0)."""
    return kp.masked_fill(mask[..., None], 0.0)


def _visible(kp: Tensor) -> Tensor:
    return kp[..., 2] > 0


def _burst_mask(count: Tensor, T: int, burst: Tensor, g: torch.Generator) -> Tensor:
    """(B, T) bool with exactly ``count[b]`` True frames per sample, clustered in runs of about
    ``burst[b]`` frames: the top-count frames of white noise box-filtered over ``burst`` frames."""
    B = count.shape[0]
    L = burst.round().clamp(min=1).long()                                     # (B,)
    Lmax = int(L.max()) if B else 1
    noise = torch.randn(B, T + Lmax, generator=g)
    csum = torch.nn.functional.pad(noise.cumsum(-1), (1, 0))                 # (B, T + Lmax + 1)
    t = torch.arange(T)[None]
    window_sum = csum.gather(1, t + L[:, None]) - csum[:, :T]              # (B, T) sums over L frames
    rank = window_sum.argsort(-1, descending=True).argsort(-1)                  # rank of each frame
    return rank < count[:, None]


def add_pixel_noise(kp: Tensor, sigma_px: float | Tensor, generator: torch.Generator) -> Tensor:
    """Gaussian pixel noise of std ``sigma_px`` (scalar or (B,)) on the visible keypoints.
    kp (B, T, K, 3) -> (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    sigma = _per_sample(sigma_px, B).to(kp).view(B, 1, 1, 1)
    noise = torch.randn(B, T, K, 2, generator=generator).to(kp) * sigma * _visible(kp)[..., None]
    return torch.cat([kp[..., :2] + noise, kp[..., 2:]], -1)


def set_confidences(kp: Tensor, fmt: KeypointFormat, generator: torch.Generator,
                    error_px: Tensor | None = None, error_scale: float = 12.0, jitter: float = 0.1) -> Tensor:
    """Detector-like confidences on the visible keypoints: the keypoint's typical confidence
    (``base_confidence``: torso high, extremities low), lowered by its localisation error
    ``error_px`` (B, T, K) as ``exp(-error / error_scale)``, times a random factor ``1 +- jitter``,
    clipped to [0.1, 1] (so it never reads as missing). kp (B, T, K, 3) -> (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    conf = base_confidence(fmt).to(kp).expand(B, T, K)
    if error_px is not None:
        conf = conf * torch.exp(-error_px / error_scale)
    conf = conf * (1 + jitter * (2 * torch.rand(B, T, K, generator=generator).to(kp) - 1))
    conf = torch.where(_visible(kp), conf.clamp(0.1, 1.0), torch.zeros_like(conf))
    return torch.cat([kp[..., :2], conf[..., None]], -1)


def drop_joints(kp: Tensor, rate: float | Tensor, generator: torch.Generator) -> Tensor:
    """Each keypoint of each frame independently missing with probability ``rate`` (scalar or (B,)).
    kp (B, T, K, 3) -> (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    p = _per_sample(rate, B).view(B, 1, 1)
    return _missing(kp, torch.rand(B, T, K, generator=generator) < p)


def hide_span(kp: Tensor, keypoints: Sequence[int] | Tensor, start: int | Tensor, length: int | Tensor) -> Tensor:
    """Hide a set of keypoints (indices, or a (K,) / (B, K) bool mask) for the frames
    ``start <= t < start + length`` (scalars or (B,)): an occlusion, e.g. legs behind a desk.
    kp (B, T, K, 3) -> (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    if isinstance(keypoints, Tensor) and keypoints.dtype == torch.bool:
        kmask = keypoints.expand(B, K)
    else:
        kmask = torch.zeros(B, K, dtype=torch.bool)
        kmask[:, list(keypoints)] = True
    t = torch.arange(T)[None]
    s, n = _per_sample(start, B)[:, None], _per_sample(length, B)[:, None]
    fmask = (t >= s) & (t < s + n)                                           # (B, T)
    return _missing(kp, fmask[:, :, None] & kmask[:, None, :])


def drop_frames(kp: Tensor, rate: float | Tensor, generator: torch.Generator, burst: float | Tensor = 4.0) -> Tensor:
    """Frames with no detection at all: exactly round(rate * T) frames per sample, in runs of
    about ``burst`` frames (1 = independent frames). kp (B, T, K, 3) -> (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    count = (_per_sample(rate, B) * T).round().long()
    mask = _burst_mask(count, T, _per_sample(burst, B), generator)
    return _missing(kp, mask[:, :, None].expand(B, T, K))


def swap_left_right(kp: Tensor, fmt: KeypointFormat, rate: float | Tensor, generator: torch.Generator,
                    burst: float | Tensor = 1.0, keypoints: Sequence[int] | None = None) -> Tensor:
    """Left/right confusions: in exactly round(rate * T) frames per sample (runs of about ``burst``)
    the keypoints (all, or the subset ``keypoints``, closed under ``fmt.flip``) trade places with
    their mirror keypoints, confidences included. kp (B, T, K, 3) -> (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    perm = list(range(K))
    for k in (range(K) if keypoints is None else keypoints):
        perm[k] = fmt.flip[k]
    if sorted(perm) != list(range(K)):
        raise ValueError("observations.py: swap_left_right keypoints must include each one's mirror")
    count = (_per_sample(rate, B) * T).round().long()
    mask = _burst_mask(count, T, _per_sample(burst, B), generator)
    out = kp.clone()
    out[mask] = kp[mask][:, perm]                                            # only the swapped frames
    return out


def add_outliers(kp: Tensor, rate: float | Tensor, generator: torch.Generator,
                 distance: tuple[float, float] = (0.25, 0.8), confidence: tuple[float, float] = (0.3, 0.7),
                 min_size_px: float = 40.0) -> Tensor:
    """Gross detector errors: each visible keypoint with probability ``rate`` (scalar or (B,)) moves
    in a random direction by ``distance`` (range, times the frame's keypoint bounding-box diagonal,
    at least ``min_size_px``) and gets a moderate confidence in the ``confidence`` range.
    kp (B, T, K, 3) -> (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    g = generator
    vis = _visible(kp)
    hit = vis & (torch.rand(B, T, K, generator=g) < _per_sample(rate, B).view(B, 1, 1))
    b, t, k = hit.nonzero(as_tuple=True)                                     # few: work on those only
    lo = torch.where(vis[..., None], kp[..., :2], math.inf).amin(2)
    hi = torch.where(vis[..., None], kp[..., :2], -math.inf).amax(2)
    size = (hi[b, t] - lo[b, t]).norm(dim=-1).clamp(min=min_size_px)         # (N,) bbox diagonal
    n = len(b)
    angle = 2 * math.pi * torch.rand(n, generator=g)
    r = size * (distance[0] + (distance[1] - distance[0]) * torch.rand(n, generator=g))
    conf = confidence[0] + (confidence[1] - confidence[0]) * torch.rand(n, generator=g)
    out = kp.clone()
    out[b, t, k] = torch.stack([kp[b, t, k, 0] + r * angle.cos(), kp[b, t, k, 1] + r * angle.sin(), conf], -1).to(kp)
    return out


def truncate_to_image(kp: Tensor, width: float | Tensor, height: float | Tensor, margin: float = 0.0) -> Tensor:
    """Keypoints outside the image (widened by ``margin`` pixels) become missing: a detector sees
    nothing there. width, height scalars or (B,). kp (B, T, K, 3) -> (B, T, K, 3)."""
    B = kp.shape[0]
    w = _per_sample(width, B).to(kp).view(B, 1, 1)
    h = _per_sample(height, B).to(kp).view(B, 1, 1)
    x, y = kp[..., 0], kp[..., 1]
    outside = (x < -margin) | (x > w + margin) | (y < -margin) | (y > h + margin)
    return _missing(kp, outside)


# ----------------------------------------------------------------------------------------------
# the random mix used in training


@dataclass(frozen=True)
class CorruptionConfig:
    """Probabilities (per sample) and ranges of the corruptions ``corrupt`` mixes."""
    clean_prob: float = 0.15                           # samples with only light noise and truncation
    clean_noise_px: float = 1.0
    noise_px: tuple[float, float] = (1.0, 8.0)
    error_scale_px: float = 20.0                       # confidence falls as exp(-error / this)
    conf_jitter: float = 0.15
    drop_joints_prob: float = 0.5
    drop_joints_rate: tuple[float, float] = (0.0, 0.12)
    hide_span_prob: float = 0.4
    hide_span_frac: tuple[float, float] = (0.15, 0.7)  # of the window
    hide_groups: tuple[tuple[str, float], ...] = (("legs", 0.35), ("lower_body", 0.25), ("left_arm", 0.1),
                                                  ("right_arm", 0.1), ("left_leg", 0.1), ("right_leg", 0.1))
    drop_frames_prob: float = 0.3
    drop_frames_rate: tuple[float, float] = (0.03, 0.3)
    burst_frames: tuple[float, float] = (1.0, 10.0)
    swap_prob: float = 0.25
    swap_rate: tuple[float, float] = (0.02, 0.12)
    swap_legs_only_prob: float = 0.5                   # detectors often swap just the legs (side views)
    outlier_prob: float = 0.3
    outlier_rate: tuple[float, float] = (0.005, 0.03)
    truncate: bool = True


def _maybe(prob: float, rng: tuple[float, float], active: Tensor, g: torch.Generator) -> Tensor:
    """(B,) parameter: uniform in ``rng`` with probability ``prob`` where ``active``, else 0."""
    B = active.shape[0]
    on = active & (torch.rand(B, generator=g) < prob)
    return torch.where(on, _uniform(*rng, B, g), torch.zeros(B))


def _random_spans(fmt: KeypointFormat, cfg: CorruptionConfig, T: int, active: Tensor, g: torch.Generator):
    """Per sample a keypoint group mask (B, K), a span start (B,) and length (B,) (0 when not hidden)."""
    B, K = active.shape[0], fmt.num_keypoints
    names, weights = zip(*cfg.hide_groups)
    masks = torch.zeros(len(names), K, dtype=torch.bool)
    for i, name in enumerate(names):
        masks[i, keypoint_group(fmt, name)] = True
    choice = torch.multinomial(torch.tensor(weights), B, replacement=True, generator=g)
    length = (_maybe(cfg.hide_span_prob, cfg.hide_span_frac, active, g) * T).round().long()
    start = (torch.rand(B, generator=g) * (T - length + 1)).long()
    return masks[choice], start, length


def corrupt(kp: Tensor, fmt: KeypointFormat, image_size: tuple[float | Tensor, float | Tensor],
            cfg: CorruptionConfig, generator: torch.Generator) -> Tensor:
    """Detector-like corruption of clean projected keypoints with a random mix per sample: some
    samples nearly clean, some heavily corrupted. kp (B, T, K, 3) (confidence 1 = projected, 0 =
    missing); image_size (width, height), scalars or (B,). Returns (B, T, K, 3)."""
    B, T, K, _ = kp.shape
    g = generator
    active = torch.rand(B, generator=g) >= cfg.clean_prob
    sigma = torch.where(active, _uniform(*cfg.noise_px, B, g), _uniform(0.0, cfg.clean_noise_px, B, g))
    out = add_pixel_noise(kp, sigma, g)
    out = set_confidences(out, fmt, g, (out[..., :2] - kp[..., :2]).norm(dim=-1), cfg.error_scale_px,
                          cfg.conf_jitter)
    burst = _uniform(*cfg.burst_frames, B, g)
    swap_rate = _maybe(cfg.swap_prob, cfg.swap_rate, active, g)
    legs_only = torch.rand(B, generator=g) < cfg.swap_legs_only_prob
    legs = keypoint_group(fmt, "legs")
    out = swap_left_right(out, fmt, torch.where(legs_only, 0.0, swap_rate), g, burst)
    out = swap_left_right(out, fmt, torch.where(legs_only, swap_rate, 0.0), g, burst, keypoints=legs)
    out = add_outliers(out, _maybe(cfg.outlier_prob, cfg.outlier_rate, active, g), g)
    out = drop_joints(out, _maybe(cfg.drop_joints_prob, cfg.drop_joints_rate, active, g), g)
    out = hide_span(out, *_random_spans(fmt, cfg, T, active, g))
    out = drop_frames(out, _maybe(cfg.drop_frames_prob, cfg.drop_frames_rate, active, g), g, burst)
    if cfg.truncate:
        out = truncate_to_image(out, *image_size)
    return out


# ----------------------------------------------------------------------------------------------
# observations


@dataclass
class Observation:
    """kp2d (B, T, 25, 3) corrupted canonical keypoints (pixels, confidence); rays (B, T, 25, 3) unit
    gravity-view rays (0 where missing); vis (B, T, 25) in [0, 1]; kp_clean (B, T, 25, 3) the
    uncorrupted projection (confidence 1 where the format has the keypoint and it is in front of the
    camera, even outside the image)."""
    kp2d: Tensor
    rays: Tensor
    vis: Tensor
    kp_clean: Tensor


def keypoints_to_rays(kp2d: Tensor, cams: CameraBatch, min_confidence: float = MIN_CONFIDENCE) -> tuple[Tensor, Tensor]:
    """The model's 2D condition, shared by training and inference. kp2d (B, T, K, 3) pixels and
    confidence -> rays (B, T, K, 3) unit gravity-view rays (0 where missing), vis (B, T, K) the
    confidence in [0, 1], 0 below ``min_confidence``."""
    conf = kp2d[..., 2]
    vis = torch.where(conf >= min_confidence, conf.clamp(0, 1), torch.zeros_like(conf))
    rays = cams.rays(kp2d[..., :2]) * (vis > 0)[..., None]
    return rays, vis


def project_markers(motion: Motion, cams: CameraBatch, fmt: KeypointFormat, min_depth: float = 0.1,
                    residual: Tensor | None = None) -> Tensor:
    """Clean keypoints of ``fmt`` seen by ``cams``: (B, T, K, 3) pixels and confidence 1, or 0
    (and x = y = 0) for markers closer than ``min_depth`` to the camera plane or behind it.
    ``residual`` (B, T, K, 3): per-marker displacements (``marker_positions``; where a source skeleton
    puts the markers instead)."""
    pos, glob = motion.fk()
    X = marker_positions(pos, glob, fmt, scale=motion.scales[:, :1], residual=residual)
    uv, depth = cams.project(X)
    front = (depth > min_depth)[..., None].to(uv)
    return torch.cat([uv * front, front], -1)


def observe(motion: Motion, cams: CameraBatch, formats: str | Sequence[str], corruption: CorruptionConfig | None,
            generator: torch.Generator, residual: Tensor | None = None) -> Observation:
    """Motion (B, T) in the cameras' gravity-view frames -> what a detector would report, in
    canonical slots, with its rays. ``formats``: one keypoint format name for the batch or one per
    sample; ``corruption`` None = clean keypoints; ``residual`` (B, T, 25, 3): canonical marker
    displacements (``project_markers``).

    Works in canonical space throughout: a format's keypoint in a canonical slot is the same marker
    (joint and offset) as the canonical one (tests/test_observations.py checks), so projecting the
    canonical markers, blanking the slots a sample's format lacks and corrupting there equals doing
    it in the format's own order and converting, with one pass for the whole batch."""
    B = motion.batch
    names = [formats] * B if isinstance(formats, str) else list(formats)
    if len(names) != B:
        raise ValueError(f"observations.py: observe got {len(names)} format names for {B} motions")
    present = torch.stack([canonical_mask(load_format(n)) for n in names])            # (B, 25)
    clean = project_markers(motion, cams, CANONICAL, residual=residual) * present[:, None, :, None]
    kp = clean if corruption is None else corrupt(clean, CANONICAL, (cams.width, cams.height), corruption,
                                                  generator)
    rays, vis = keypoints_to_rays(kp, cams)
    return Observation(kp, rays, vis, clean)
