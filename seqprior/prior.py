"""The user-facing prior: load a checkpoint, sample, inpaint, reconstruct from 2D keypoints."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import torch
from torch import Tensor

from .camera import Camera
from .checkpoint import CheckpointError, load_checkpoint, require_prior
from .cleanup import close_seams, lock_feet, plant_feet
from .diffusion import DiffusionConfig, as_generator, ddim_sample, sample_times, with_inpainting
from .leg_completion import LegCompleter, load_leg_completer
from .lifter import Lifter, load_lifter
from .masks import known_to_joint_mask
from .model import Denoiser, ModelConfig
from .motion import (FEATURE_DIM, ROOT_POS, FeatureStats, Motion, feature_joint_mask, resample_motion,
                     same_rate, source_positions, unpack_features)
from .progress import tick
from .skeleton import ASSETS
from .windows import split_windows, window_starts

DEFAULT_CHECKPOINT = ASSETS / "prior.pt"
VIRTUAL_CAMERA_HEIGHT = 1.3    # m: where inpainting places its virtual camera over a world-frame motion
VIRTUAL_CAMERA_DISTANCE = 4.5  # m


def _ticking(denoiser):
    """The denoiser, advancing the active progress bar (``progress.tick``) once per call."""
    def wrapped(x, t, **cond):
        out = denoiser(x, t, **cond)
        tick()
        return out
    return wrapped


class Prior:
    """A trained denoiser with its feature statistics and configs."""

    def __init__(self, model: Denoiser, stats: FeatureStats, diffusion: DiffusionConfig, device="cpu",
                 lifter: Lifter | None = None, fps: float = 30.0, legs: LegCompleter | None = None):
        self.model = model.eval().requires_grad_(False)
        self.lifter = None if lifter is None else lifter.to(device).eval().requires_grad_(False)
        self.legs = None if legs is None else legs.eval().requires_grad_(False)   # on the CPU, as the motion is
        self.stats = FeatureStats(stats.mean.to(device), stats.std.to(device))
        self.diffusion = diffusion
        self.device = torch.device(device)
        self.fps = fps                # the frame rate it learnt motion at: it reconstructs at this rate

    @property
    def window(self) -> int:
        return self.model.cfg.frames

    @classmethod
    def load(cls, path: str | Path | None = None, device: str = "cpu") -> "Prior":
        """Load a checkpoint (the shipped ``assets/prior.pt`` by default); EMA weights when present."""
        from .config import from_dict
        ck = load_checkpoint(path or DEFAULT_CHECKPOINT, map_location=device)
        config = require_prior(ck, path or DEFAULT_CHECKPOINT)
        model = Denoiser(from_dict(ModelConfig, config["model"]))
        weights = ck.get("ema") or ck["model"]
        try:
            model.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in weights.items()})
        except RuntimeError:
            raise CheckpointError(f"{path or DEFAULT_CHECKPOINT}: weights do not match the model its config "
                                  "describes (made by another seqprior version?)") from None
        stats = FeatureStats(ck["stats"]["mean"].float(), ck["stats"]["std"].float())
        lifter = load_lifter(ck["lifter"], path or DEFAULT_CHECKPOINT) if "lifter" in ck else None
        legs = load_leg_completer(ck["legs"], path or DEFAULT_CHECKPOINT) if "legs" in ck else None
        fps = float(ck["config"].get("data", {}).get("fps", 30.0))
        return cls(model.to(device), stats, from_dict(DiffusionConfig, ck["config"]["diffusion"]), device, lifter, fps,
                   legs)

    # -- core: denoise a batch of windows -------------------------------------------------------------
    def denoise_windows(self, rays: Tensor, vis: Tensor, known: Tensor, known_mask: Tensor, steps: int,
                        generator: torch.Generator, guidance=None, noise_scale: float = 1.0) -> Tensor:
        """All windows in parallel. rays (N, W, 25, 3), vis (N, W, 25), known (N, W, D) world features,
        known_mask (N, W, D) bool; guidance: optional wrapper ``denoiser -> denoiser`` working on
        normalised features; noise_scale: the starting noise's scale (1: a draw; 0: the deterministic
        DDIM path from the noise-free start). Returns denormalised features (N, W, D)."""
        N, W = vis.shape[:2]
        kn = self.stats.normalize(known.to(self.device))
        km = known_mask.to(self.device)
        den = with_inpainting(self.model, kn, km)
        if guidance is not None:
            den = guidance(den)
        den = _ticking(den)
        x = noise_scale * torch.randn(N, W, FEATURE_DIM, generator=generator).to(self.device)
        cond = dict(rays=rays.to(self.device), vis=vis.to(self.device), known=kn, known_mask=km.float())
        with torch.no_grad():
            x0 = ddim_sample(den, x, sample_times(steps, self.diffusion).to(self.device), cond=cond,
                             cfg=self.diffusion)
        return self.stats.denormalize(x0)

    def _sequential(self, known: Tensor, mask: Tensor, steps: int, generator: torch.Generator,
                    overlap: int = 8) -> Tensor:
        """Long motion without 2D: windows one after another, each conditioned on the end of the last.
        known, mask: (B, T, D). Returns (B, T, D) features."""
        B, T, D = known.shape
        W = self.window
        starts = window_starts(T, W, W - overlap)
        out, done = known.clone(), torch.zeros(B, T, D, dtype=torch.bool)
        for s in starts:
            sl = slice(s, min(s + W, T))
            kn = split_windows(torch.where(done, out, known)[:, sl], [0], W)
            km = split_windows((mask | done)[:, sl], [0], W)
            K = self.model.cfg.keypoints       # no 2D: zero rays, zero visibility
            y = self.denoise_windows(torch.zeros(B, W, K, 3), torch.zeros(B, W, K), kn, km, steps, generator).cpu()
            out[:, sl] = y[:, : sl.stop - s]
            done[:, sl] = True
        return out

    # -- the API --------------------------------------------------------------------------------------
    def sample(self, frames: int = 120, n: int = 1, seed: int | torch.Generator = 0, steps: int | None = None,
               fps: float = 30.0) -> Motion:
        """n unconditional motions of ``frames`` frames at ``fps``, world frame with the ground at y = 0
        (made at the prior's own frame rate and resampled: it knows motion at the speed it learnt it)."""
        from .ground import estimate_ground, to_world
        if frames < 1 or n < 1:
            raise ValueError(f"sample: frames and n must be at least 1, got frames={frames}, n={n}")
        g = as_generator(seed)
        work = frames if same_rate(fps, self.fps) else len(source_positions(frames, fps, self.fps))
        zeros = torch.zeros(n, work, FEATURE_DIM)
        x = self._sequential(zeros, zeros.bool(), self._steps(steps), g)
        motion = Motion.from_features(x, fps=self.fps)
        motion = plant_feet(lock_feet(to_world(motion, estimate_ground(motion.fk()[0], motion.contacts))))
        return motion if same_rate(fps, self.fps) else resample_motion(motion, fps, frames)

    def inpaint(self, motion: Motion, known: Tensor, seed: int | torch.Generator = 0,
                steps: int | None = None) -> Motion:
        """Fill what ``known`` leaves unknown. motion: world frame (ground y = 0), batch 1;
        known: (T,) whole frames or (T, 22) joints (a tensor or an array), True = keep. Known values are
        kept exactly. A motion at another frame rate than the prior's is inpainted at the prior's (each
        of those frames known as the nearest input frame is) and resampled back."""
        T = motion.frames
        known = torch.as_tensor(known).bool().cpu()
        joints = known_to_joint_mask(known, T)[None].expand(motion.batch, -1, -1)            # (B, T, J)
        mask = feature_joint_mask(joints)                                                     # (B, T, D)
        x0 = motion.features().detach().cpu().float()
        if T > 1 and not same_rate(motion.fps, self.fps):
            near = source_positions(T, motion.fps, self.fps).round().long()
            work = self.inpaint(resample_motion(motion, self.fps), joints[0, near], seed, steps)
            back = resample_motion(work, motion.fps, T)
            root, rot, contacts = unpack_features(torch.where(mask, x0, back.features()))
            return replace(back, root_pos=root, rot=rot, contacts=contacts)
        shift = self._virtual_camera_shift(x0, mask)
        x = x0.clone()
        x[..., ROOT_POS] -= shift
        y = self._sequential(x, mask, self._steps(steps), as_generator(seed))
        y[..., ROOT_POS] += shift
        y = torch.where(mask, x0, y)
        scales = motion.scales.cpu()
        out = close_seams(Motion.from_features(y, scales, motion.fps), Motion.from_features(x0, scales, motion.fps),
                          joints)
        free = ~joints[..., 0]
        return plant_feet(lock_feet(out, free=free), free=free)

    def _steps(self, steps: int | None) -> int:
        """None: the diffusion config's count; any other value goes to the sampler, which refuses < 1."""
        return self.diffusion.sample_steps if steps is None else steps

    @staticmethod
    def _virtual_camera_shift(x: Tensor, mask: Tensor) -> Tensor:
        """World -> a gravity-view frame of a virtual camera in front of the motion. (B, T, D) -> (B, 1, 3)."""
        root = x[..., ROOT_POS]
        m = mask[..., :1].float()
        centre = (root * m).sum(1) / m.sum(1).clamp(min=1)                       # (B, 3)
        shift = torch.stack([centre[:, 0], torch.full_like(centre[:, 0], VIRTUAL_CAMERA_HEIGHT),
                             centre[:, 2] - VIRTUAL_CAMERA_DISTANCE], -1)
        return shift[:, None]

    def reconstruct(self, keypoints, camera: Camera, steps: int | None = None, seed: int | torch.Generator = 0,
                    **kw) -> Motion:
        """2D keypoints (``seqprior.keypoints.Keypoints``) -> world motion, one per person track. ``seed``
        only matters with ``cfg=ReconstructConfig(sample_noise > 0)``: by default the sampling starts
        from no noise."""
        from .reconstruct import reconstruct
        return reconstruct(self, keypoints, camera, steps=steps, seed=seed, **kw)
