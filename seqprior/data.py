"""The training data pipeline: clean motion windows (procedural synthetic and retargeted BVH) ->
random cameras -> gravity-view features and corrupted 2D keypoints, as one ``Batch``.

Randomness is explicit: every sampling function takes a ``torch.Generator``; ``TrainingData`` owns one
(seeded) for callers that do not pass their own. Validation draws from a separate seed stream
(``VALIDATION_SEED_OFFSET``) and from held-out BVH clips, so it never overlaps training.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field, fields, replace
from functools import lru_cache
from pathlib import Path
from typing import Iterator

import torch
from torch import Tensor

from .bvh import BVHError, read_bvh, retarget
from .keypoint_formats import FORMATS, NUM_CANONICAL, convention_shifts, mirror_canonical
from .motion import Motion
from .observations import CameraBatch, CameraConfig, CorruptionConfig, observe, sample_cameras
from .rotations import matrix_to_rot6d, rot6d_to_matrix, yaw_matrix
from .skeleton import mirror_rotations
from .synthetic import SyntheticConfig, generate

# validation generators are seeded far above any training seed (torch's CPU generator keeps only the
# low 32 bits of a seed, so the offset must stay below 2**32 to stay distinct)
VALIDATION_SEED_OFFSET = 0x5EED0000
CONTACT_MIRROR = (2, 3, 0, 1)        # left_ankle, left_foot, right_ankle, right_foot -> swapped


class DataError(ValueError):
    """A bad data configuration; the message names the file or folder and the problem."""


@dataclass(frozen=True)
class DataConfig:
    frames: int = 64
    fps: float = 30.0
    batch_size: int = 64
    synthetic_fraction: float | None = None   # None: 0.5 with BVH clips, 1.0 without
    synthetic_pool: int = 0                   # > 0: generate this many synthetic clips once and draw
                                              # augmented windows from them (CPU training: generation is slow)
    bvh_dir: str | None = None
    holdout: tuple[str, ...] = ()             # BVH file stems kept for validation
    format_weights: tuple[tuple[str, float], ...] = (("body25", 0.6), ("coco17", 0.2), ("coco18", 0.1),
                                                     ("mediapipe33", 0.1))
    mirror_prob: float = 0.5
    reverse_prob: float = 0.0                 # windows played backwards (kinematics stay plausible: a
                                              # walk reversed is a walk backwards)
    speed_range: tuple[float, float] = (0.8, 1.25)
    short_clip_speed: float | None = 0.5      # a clip shorter than a window's span at the drawn speed is
                                              # played slower to fill it, down to this speed (CMU's runs
                                              # are 1.1-1.4 s, most walks 2.3-2.6 s: with None they are
                                              # skipped, as in every shipped stage before 8)
    position_range: float = 3.0               # metres, random ground-plane placement of BVH windows
    source_markers: bool = False              # BVH windows: 2D markers where the source skeleton puts
                                              # them (real proportions), not where ours does
    marker_convention_prob: float = 0.0       # per window and ``keypoint_formats.CONVENTION_GROUPS`` group
                                              # (hips, neck, feet), the chance its markers sit a uniform
                                              # fraction of the way onto the joints (2D sources disagree
                                              # on where a hip keypoint is)
    marker_jitter: float = 0.0                # std (m) of a per-window displacement of every marker
    camera: CameraConfig = field(default_factory=CameraConfig)
    corruption: CorruptionConfig = field(default_factory=CorruptionConfig)
    synthetic: SyntheticConfig = field(default_factory=SyntheticConfig)


@dataclass
class Batch:
    """x0 (B, T, 139) clean gravity-view features; scales (B, 4); kp2d (B, T, 25, 3) corrupted
    canonical keypoints; rays (B, T, 25, 3); vis (B, T, 25); kp_clean (B, T, 25, 3) uncorrupted
    projection; ground_y (B,) ground height in the gravity-view frame; cams; synthetic (B,) bool."""
    x0: Tensor
    scales: Tensor
    kp2d: Tensor
    rays: Tensor
    vis: Tensor
    kp_clean: Tensor
    ground_y: Tensor
    cams: CameraBatch
    synthetic: Tensor

    def to(self, device) -> "Batch":
        return Batch(**{f.name: getattr(self, f.name).to(device) for f in fields(self)})


# ----------------------------------------------------------------------------------------------
# motion augmentation


def cat_motions(motions: list[Motion]) -> Motion:
    """Concatenate motion batches of the same length along the batch."""
    motions = [m for m in motions if m.batch > 0]
    cat = lambda name: torch.cat([getattr(m, name).float() for m in motions])  # noqa: E731
    return Motion(cat("root_pos"), cat("rot"), cat("contacts"), cat("scales"), motions[0].fps)


def mirror_motion(motion: Motion, mask: Tensor | None = None) -> Motion:
    """Mirror across the YZ plane (x -> -x, left <-> right) the motions where mask (B,) is True (all if None)."""
    idx = slice(None) if mask is None else mask.nonzero()[:, 0]           # compute only the mirrored ones
    root, rot, contacts = motion.root_pos.clone(), motion.rot.clone(), motion.contacts.clone()
    root[idx] = motion.root_pos[idx] * root.new_tensor([-1.0, 1.0, 1.0])
    rot[idx] = mirror_rotations(motion.rot[idx])
    contacts[idx] = motion.contacts[idx][..., list(CONTACT_MIRROR)]
    return replace(motion, root_pos=root, rot=rot, contacts=contacts)


def place_motion(motion: Motion, yaw: Tensor, position: Tensor) -> Motion:
    """Turn each motion about +Y by yaw (B,) around its mean pelvis position, then move that point to
    position (B, 3) (its y is ignored: the ground stays at y = 0)."""
    R = yaw_matrix(yaw).to(motion.root_pos)                                   # (B, 3, 3)
    centre = motion.root_pos.mean(1, keepdim=True) * motion.root_pos.new_tensor([1.0, 0.0, 1.0])
    target = position.to(motion.root_pos)[:, None] * motion.root_pos.new_tensor([1.0, 0.0, 1.0])
    root = (motion.root_pos - centre) @ R.transpose(-1, -2) + target          # row form of R @ x
    rot = motion.rot.clone()
    rot[:, :, 0] = R[:, None] @ motion.rot[:, :, 0]
    return replace(motion, root_pos=root, rot=rot)


def _lerp(x: Tensor, i0: Tensor, i1: Tensor, w: Tensor) -> Tensor:
    """Rows of x (N, ...) interpolated between indices i0, i1 (n, T) by weights w (n, T) -> (n, T, ...)."""
    w = w.view(*w.shape, *[1] * (x.dim() - 1))
    return x[i0] * (1 - w) + x[i1] * w


class MotionWindows:
    """Random T-frame windows of long clips (each a batch-1 Motion at ``fps``, ground y = 0), with a
    speed change (a window of round(T * speed) frames resampled to T: positions and 6D rotations
    linear, contacts nearest), a random mirror, reversal in time (``reverse_prob``), heading and ground
    position. Windows stay in the ground frame.
    With ``residuals`` (per clip (frames, 25, 3) ``mocap_markers.marker_residuals`` or None for none)
    ``draw`` also gives each window's canonical marker displacements, resampled and mirrored alike."""

    def __init__(self, clips: list[Motion], frames: int, speed_range: tuple[float, float] = (1.0, 1.0),
                 mirror_prob: float = 0.0, position_range: float = 0.0,
                 residuals: list[Tensor | None] | None = None, reverse_prob: float = 0.0,
                 short_clip_speed: float | None = None):
        self.T, self.speed_range, self.reverse_prob = frames, speed_range, reverse_prob
        self.mirror_prob, self.position_range = mirror_prob, position_range
        # a clip needs a window at the top speed, or, with short_clip_speed, one at that speed (slower
        # windows of it then span the whole clip)
        need = math.ceil(frames * (max(speed_range) if short_clip_speed is None else short_clip_speed))
        if residuals is not None:
            residuals = [r if r is not None else torch.zeros(c.frames, NUM_CANONICAL, 3)
                         for c, r in zip(clips, residuals) if c.frames >= need]
        clips = [c for c in clips if c.frames >= need]
        if not clips:
            raise DataError(f"data.py: no clip has the {need} frames a window needs")
        self.fps = clips[0].fps
        self.lengths = torch.tensor([c.frames for c in clips])
        self.offsets = torch.cumsum(self.lengths, 0) - self.lengths
        self.root = torch.cat([c.root_pos[0].float() for c in clips])                   # (N, 3)
        self.r6 = torch.cat([matrix_to_rot6d(c.rot[0].float()) for c in clips])         # (N, J, 6)
        self.contacts = torch.cat([c.contacts[0].float() for c in clips])               # (N, 4)
        self.scales = torch.cat([c.scales.float() for c in clips])                      # (C, 4)
        self.residual = None if residuals is None else torch.cat([r.float() for r in residuals])  # (N, 25, 3)

    def __len__(self) -> int:
        return int(self.lengths.sum())

    def sample(self, n: int, generator: torch.Generator) -> Motion:
        """n augmented windows: a Motion (n, T) in a ground frame."""
        return self.draw(n, generator)[0]

    def draw(self, n: int, generator: torch.Generator) -> tuple[Motion, Tensor | None]:
        """n augmented windows (a Motion (n, T) in a ground frame) and their marker residuals
        (n, T, 25, 3), or None when the windows have none."""
        g, T = generator, self.T
        speed = self.speed_range[0] + (self.speed_range[1] - self.speed_range[0]) * torch.rand(n, generator=g)
        span = (T * speed).round().clamp(min=2)                                  # source frames per window
        # clips drawn by length (a short clip's window holds all of it: as if it were a window long),
        # so every frame is about equally likely
        clip = torch.multinomial(self.lengths.float().clamp(min=T), n, replacement=True, generator=g)
        span = torch.minimum(span, self.lengths[clip].float())
        start = (torch.rand(n, generator=g) * (self.lengths[clip] - span + 1)).floor()
        s = start[:, None] + torch.linspace(0, 1, T)[None] * (span[:, None] - 1)   # (n, T) source times
        if self.reverse_prob > 0:
            s = torch.where((torch.rand(n, generator=g) < self.reverse_prob)[:, None], s.flip(1), s)
        i0 = s.floor().long()
        i1 = torch.minimum(i0 + 1, self.lengths[clip, None] - 1)
        base, w = self.offsets[clip, None], s - i0
        r6 = _lerp(self.r6, base + i0, base + i1, w)
        motion = Motion(_lerp(self.root, base + i0, base + i1, w), rot6d_to_matrix(r6),
                        self.contacts[base + s.round().long()], self.scales[clip], self.fps)
        mirror = torch.rand(n, generator=g) < self.mirror_prob
        motion = mirror_motion(motion, mirror)
        yaw = 2 * math.pi * torch.rand(n, generator=g)
        pos = (2 * torch.rand(n, 3, generator=g) - 1) * self.position_range
        residual = None
        if self.residual is not None:
            residual = _lerp(self.residual, base + i0, base + i1, w)                   # (n, T, 25, 3)
            # a mirrored marker is its mirror partner's, in the mirrored (diag(-1, 1, 1)-conjugated) joint frame
            residual = torch.where(mirror[:, None, None, None], mirror_canonical(residual), residual)
        return place_motion(motion, yaw, pos), residual


# ----------------------------------------------------------------------------------------------
# batches


@lru_cache(maxsize=4)
def load_clips(folder: str, fps: float) -> dict[str, tuple[Motion, Tensor | None]]:
    """Every .bvh below ``folder``, retargeted at ``fps``, with its marker residuals (None where the
    source skeleton's joints are not the known ones), by file stem (cached: training and validation
    share one load). Files that fail to load are skipped with a warning; none loaded is a DataError."""
    paths = sorted(Path(folder).rglob("*.bvh"))
    if not paths:
        raise DataError(f"{folder}: no .bvh files found (searched recursively)")
    clips = {}
    for path in paths:
        try:
            motion, info = retarget(read_bvh(path), fps)
        except BVHError as e:
            warnings.warn(f"skipping {e}")
            continue
        clips[path.stem] = (motion, _residuals(motion, info))
    if not clips:
        raise DataError(f"{folder}: no .bvh file could be read ({len(paths)} tried; see the warnings)")
    return clips


def _residuals(motion: Motion, info: dict) -> Tensor | None:
    from .mocap_markers import marker_residuals
    pos, glob = motion.fk()
    scale = motion.scales[:, :1].expand(-1, motion.frames)[0]
    try:
        return marker_residuals(pos[0], glob[0], scale, info["source_positions"].float(), info["source_names"],
                                info["source_rotations"].float()).float()
    except ValueError:                       # not a skeleton whose joints we know: our markers only
        return None


def _split_clips(cfg: DataConfig) -> tuple[list, list]:
    """(training, held-out) (Motion, residual) pairs of ``cfg.bvh_dir``; both empty without one."""
    if cfg.bvh_dir is None:
        return [], []
    clips = load_clips(str(cfg.bvh_dir), float(cfg.fps))
    missing = set(cfg.holdout) - set(clips)
    if missing:
        raise DataError(f"{cfg.bvh_dir}: holdout clips not found: {', '.join(sorted(missing))}")
    return ([m for k, m in clips.items() if k not in cfg.holdout], [clips[k] for k in cfg.holdout])


def _windows(pairs: list, cfg: DataConfig, augment: bool = True) -> MotionWindows:
    """Windows of (Motion, residual) pairs, with residuals when ``cfg.source_markers``."""
    clips = [m for m, _ in pairs]
    residuals = [r for _, r in pairs] if cfg.source_markers else None
    if not augment:
        return MotionWindows(clips, cfg.frames, position_range=cfg.position_range, residuals=residuals)
    return MotionWindows(clips, cfg.frames, cfg.speed_range, cfg.mirror_prob, cfg.position_range, residuals,
                         reverse_prob=cfg.reverse_prob, short_clip_speed=cfg.short_clip_speed)


def _draw_formats(n: int, cfg: DataConfig, g: torch.Generator) -> list[str]:
    """n keypoint format names drawn by ``cfg.format_weights``."""
    names, weights = zip(*cfg.format_weights)
    unknown = set(names) - set(FORMATS)
    if unknown:
        raise DataError(f"data.py: unknown keypoint formats in format_weights: {sorted(unknown)}")
    choice = torch.multinomial(torch.tensor(weights, dtype=torch.float), n, replacement=True, generator=g)
    return [names[i] for i in choice.tolist()]


def make_batch(motion: Motion, synthetic: Tensor, cfg: DataConfig, generator: torch.Generator,
               residual: Tensor | None = None) -> Batch:
    """Ground-frame motions (B, T) -> a training ``Batch``: cameras, gravity-view features, 2D
    (markers displaced by ``residual`` (B, T, 25, 3) where given)."""
    motion_gv, cams = sample_cameras(motion, cfg.camera, generator)
    if cfg.marker_convention_prob > 0 or cfg.marker_jitter > 0:
        shift = convention_residual(motion.batch, cfg.marker_convention_prob, cfg.marker_jitter, generator)
        residual = shift if residual is None else residual + shift
    obs = observe(motion_gv, cams, _draw_formats(motion.batch, cfg, generator), cfg.corruption, generator,
                  residual)
    return Batch(motion_gv.features(), motion_gv.scales, obs.kp2d, obs.rays, obs.vis, obs.kp_clean,
                 cams.ground_y, cams, synthetic)


def convention_residual(n: int, prob: float, jitter: float, generator: torch.Generator) -> Tensor:
    """Per-window marker displacements (``marker_positions``' residual) for 2D sources that place keypoints
    elsewhere than ours: each ``CONVENTION_GROUPS`` group, with probability ``prob``, moved a uniform
    fraction of the way onto its joints, and every marker by N(0, jitter^2) metres. -> (n, 1, 25, 3)."""
    shifts = convention_shifts()                                                  # (G, 25, 3)
    G = shifts.shape[0]
    t = torch.rand(n, G, generator=generator) * (torch.rand(n, G, generator=generator) < prob)
    d = torch.einsum("ng,gkc->nkc", t, shifts) + jitter * torch.randn(n, NUM_CANONICAL, 3, generator=generator)
    return d[:, None]


def _synthetic_config(cfg: DataConfig) -> SyntheticConfig:
    return replace(cfg.synthetic, frames=cfg.frames, fps=cfg.fps)


def _mixed_batch(n: int, frac: float, windows: MotionWindows | None, cfg: DataConfig,
                 g: torch.Generator, pool: MotionWindows | None = None) -> Batch:
    """n windows, round(n * frac) of them synthetic (fresh, or from ``pool``), the rest from ``windows``."""
    n_syn = n if windows is None else int(round(n * frac))
    parts, residual = [], None
    if n_syn:
        parts.append(pool.sample(n_syn, g) if pool is not None else generate(n_syn, _synthetic_config(cfg), g)[0])
    if n - n_syn:
        motion, res = windows.draw(n - n_syn, g)
        parts.append(motion)
        if res is not None:                  # synthetic motion is our skeleton: no displacement
            residual = torch.cat([res.new_zeros(n_syn, *res.shape[1:]), res])
    synthetic = torch.arange(n) < n_syn
    return make_batch(cat_motions(parts), synthetic, cfg, g, residual)


def synthetic_pool(cfg: DataConfig, seed: int, chunk: int = 64) -> MotionWindows:
    """``cfg.synthetic_pool`` synthetic clips long enough for the speed augmentation, made once
    (deterministic for ``seed``), as a window source with the usual augmentation."""
    from .progress import Progress
    frames = math.ceil(cfg.frames * max(cfg.speed_range)) + 1
    syn = replace(cfg.synthetic, frames=frames, fps=cfg.fps)
    g = torch.Generator().manual_seed(seed)
    clips = []
    with Progress(cfg.synthetic_pool, "synthetic pool") as bar:
        while len(clips) < cfg.synthetic_pool:
            m = generate(min(chunk, cfg.synthetic_pool - len(clips)), syn, g)[0]
            clips += [m[i] for i in range(m.batch)]
            bar.update(m.batch)
    return MotionWindows(clips, cfg.frames, cfg.speed_range, cfg.mirror_prob, cfg.position_range,
                         reverse_prob=cfg.reverse_prob)


class TrainingData:
    """Endless random training batches: synthetic windows mixed with augmented BVH windows."""

    def __init__(self, cfg: DataConfig, seed: int = 0):
        self.cfg = cfg
        train, _ = _split_clips(cfg)
        self.windows = _windows(train, cfg) if train else None
        frac = cfg.synthetic_fraction if cfg.synthetic_fraction is not None else 0.5
        self.synthetic_fraction = 1.0 if self.windows is None else float(frac)
        self.pool = synthetic_pool(cfg, seed + 7919) if cfg.synthetic_pool > 0 else None
        self.generator = torch.Generator().manual_seed(seed)

    def batch(self, generator: torch.Generator | None = None) -> Batch:
        """One batch of ``cfg.batch_size`` windows (randomness from ``generator`` or the own one)."""
        g = self.generator if generator is None else generator
        return _mixed_batch(self.cfg.batch_size, self.synthetic_fraction, self.windows, self.cfg, g, self.pool)

    def get_state(self) -> Tensor:
        return self.generator.get_state()

    def set_state(self, state: Tensor) -> None:
        self.generator.set_state(state)

    def batches(self, workers: int = 1, prefetch: int = 2) -> Iterator[Batch]:
        """Endless batches from the own generator, the same sequence as repeated ``batch()``. With
        ``workers=1`` they are made in a DataLoader worker process (a thread would fight the trainer
        for the GIL), ``prefetch`` ahead; the own generator state follows the consumed batches, so
        ``get_state`` after k batches resumes exactly at batch k + 1."""
        if workers not in (0, 1):
            raise DataError(f"data.py: batches(workers={workers}): one stream, so 0 or 1 worker")
        if workers == 0:
            while True:
                yield self.batch()
        loader = torch.utils.data.DataLoader(_BatchStream(self), batch_size=None, num_workers=1,
                                             prefetch_factor=prefetch)
        for batch, state in loader:
            self.generator.set_state(state)
            yield batch


class _BatchStream(torch.utils.data.IterableDataset):
    """(batch, generator state after it) pairs of a TrainingData, from a copy of its generator."""

    def __init__(self, data: TrainingData):
        self.data, self.state = data, data.get_state()

    def __iter__(self):
        g = torch.Generator()
        g.set_state(self.state)
        while True:
            yield self.data.batch(g), g.get_state()


def validation_batches(cfg: DataConfig, n: int, seed: int = 0) -> dict[str, list[Batch]]:
    """Deterministic held-out batches of ``cfg.batch_size`` windows, n windows per source:
    "synthetic" (from a seed stream training never uses) and, with held-out BVH clips, "bvh"
    (their windows at natural speed, unmirrored)."""
    g = torch.Generator().manual_seed(VALIDATION_SEED_OFFSET + seed)
    sizes = [min(cfg.batch_size, n - i) for i in range(0, n, cfg.batch_size)]
    out = {"synthetic": [_mixed_batch(b, 1.0, None, cfg, g) for b in sizes]}
    _, held = _split_clips(cfg)
    if held:
        windows = _windows(held, cfg, augment=False)
        out["bvh"] = [_mixed_batch(b, 0.0, windows, cfg, g) for b in sizes]
    return out
