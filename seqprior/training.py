"""The training loop: synthetic (+ BVH) windows -> conditional diffusion with geometry losses, EMA,
resume, validation, loss plot; CPU, one GPU, or several with torchrun (DistributedDataParallel)."""
from __future__ import annotations

import copy
import json
import math
import os
import time
from pathlib import Path

import torch
from torch import Tensor

from .checkpoint import load_checkpoint, require_prior, save_checkpoint
from .config import Preset
from .diffusion import ddim_sample, q_sample, sample_times, training_times
from .losses import fk_features, total_loss
from .masks import sample_known_masks
from .model import Denoiser
from .motion import FeatureStats
from .progress import Progress


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is available")
    return torch.device(name)


def _dist_info() -> tuple[int, int]:
    return int(os.environ.get("RANK", 0)), int(os.environ.get("WORLD_SIZE", 1))


def compute_stats(data, n_windows: int, generator: torch.Generator, model: Denoiser) -> FeatureStats:
    """Normalisation of the motion features (returned) and of the model's 2D condition (set on it)."""
    xs, rays, vis, n = [], [], [], 0
    while n < n_windows:
        b = data.batch(generator)
        xs.append(b.x0)
        rays.append(b.rays)
        vis.append(b.vis)
        n += b.x0.shape[0]
    model.set_condition_stats(torch.cat(rays)[:n_windows], torch.cat(vis)[:n_windows])
    return FeatureStats.from_data(torch.cat(xs)[:n_windows])


def lr_at(step: int, p: Preset) -> float:
    tc = p.train
    if step < tc.warmup:
        return tc.lr * (step + 1) / tc.warmup
    frac = min(1.0, (step - tc.warmup) / max(1, tc.steps - tc.warmup))
    return tc.lr * (tc.min_lr_ratio + (1 - tc.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * frac)))


def train_step(model, batch, stats: FeatureStats, p: Preset, gen: torch.Generator, device) -> tuple[Tensor, dict]:
    """One loss evaluation on a batch. Condition dropout (2D and known-3D) is drawn from ``gen``."""
    x0 = batch.x0.to(device)
    B, T, D = x0.shape
    x0n = stats.normalize(x0)
    t = training_times(B, p.train.time_power, gen).to(device)
    noise = torch.randn(x0.shape, generator=gen).to(device)
    xt = q_sample(x0n, t, noise, p.diffusion.schedule_shift)
    keep2d = (torch.rand(B, generator=gen) >= p.train.p_drop_2d).float().to(device)
    vis = batch.vis.to(device) * keep2d[:, None, None]
    known = sample_known_masks(B, T, p.train.p_known, gen).to(device)
    pred_n = model(xt, t, batch.rays.to(device), vis, x0n, known.float())
    return total_loss(pred_n, x0n, stats.denormalize(pred_n), x0, batch.scales.to(device), p.train.loss)



@torch.no_grad()
def validate(model, batches, stats: FeatureStats, p: Preset, device, steps: int = 10) -> dict:
    """Conditional reconstruction from the (corrupted) 2D of held-out windows: root-aligned MPJPE (mm)."""
    out = {}
    for name, group in batches.items():
        errs = []
        for b in group:
            gen = torch.Generator().manual_seed(0)
            x = torch.randn(b.x0.shape, generator=gen).to(device)
            zeros = torch.zeros_like(x)
            cond = dict(rays=b.rays.to(device), vis=b.vis.to(device), known=zeros, known_mask=zeros)
            xn = ddim_sample(model, x, sample_times(steps, p.diffusion).to(device), cond=cond, cfg=p.diffusion)
            pred, _, _ = fk_features(stats.denormalize(xn), b.scales.to(device))
            gt, _, _ = fk_features(b.x0.to(device), b.scales.to(device))
            rel = lambda j: j - j[..., :1, :]  # noqa: E731
            errs.append((rel(pred) - rel(gt)).norm(dim=-1).mean().item() * 1000)
        out[f"val_{name}_mpjpe_mm"] = sum(errs) / len(errs)
    return out


class Trainer:
    """Holds model, EMA, optimiser, data and RNG state; ``run()`` trains to ``preset.train.steps``."""

    def __init__(self, preset: Preset, out_dir: str | Path, device: str = "auto", resume: bool = False,
                 init: str | Path | None = None, log=print):
        self.p, self.out, self.log = preset, Path(out_dir), log
        self.rank, self.world = _dist_info()
        if self.world > 1:
            self._init_distributed(device)
        else:
            self.device = resolve_device(device)
        from .data import TrainingData, validation_batches
        torch.manual_seed(preset.train.seed)
        self.model = Denoiser(preset.model).to(self.device)
        self.ema = copy.deepcopy(self.model).requires_grad_(False)
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=preset.train.lr,
                                     weight_decay=preset.train.weight_decay, betas=(0.9, 0.99))
        self.data = TrainingData(preset.data, seed=preset.train.seed + 1000 * self.rank)
        self.gen = torch.Generator().manual_seed(preset.train.seed + 1000 * self.rank)
        self.step, self.history = 0, {"step": [], "loss": [], "val": []}
        if resume and (self.out / "last.pt").exists():
            self._load(self.out / "last.pt")
        else:
            if resume:
                self.log(f"--resume: {self.out / 'last.pt'} not found, starting fresh")
            if init is not None:
                self._init_from(Path(init))
            else:
                self.stats = compute_stats(self.data, preset.train.stats_windows,
                                           torch.Generator().manual_seed(12345), self.model)
                self.ema.load_state_dict(self.model.state_dict())
        self.val = validation_batches(preset.data, preset.train.val_windows, seed=987654)
        self.net = self.model
        if self.world > 1:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[self.device.index] if self.device.type == "cuda" else None)

    def _init_distributed(self, device: str) -> None:
        use_cuda = device in ("auto", "cuda") and torch.cuda.is_available()
        torch.distributed.init_process_group("nccl" if use_cuda else "gloo")
        local = int(os.environ.get("LOCAL_RANK", 0))
        self.device = torch.device(f"cuda:{local}") if use_cuda else torch.device("cpu")
        if use_cuda:
            torch.cuda.set_device(self.device)

    def _init_from(self, path: Path) -> None:
        """Fine-tuning: weights, EMA and normalisation from another run's checkpoint (same model
        config); optimiser, step and data stream start fresh under this run's config."""
        ck = load_checkpoint(path, map_location=self.device)
        if require_prior(ck, path)["model"] != self.p.to_dict()["model"]:
            raise ValueError(f"{path}: --init needs a checkpoint with the same model config as this run")
        ema = ck["ema"]                      # an exported checkpoint has only the EMA weights
        self.model.load_state_dict(ck.get("model", ema))
        self.ema.load_state_dict(ema)
        self.stats = FeatureStats(ck["stats"]["mean"], ck["stats"]["std"])
        self.log(f"initialised from {path} (its step {ck.get('step', '?')})")

    def _load(self, path: Path) -> None:
        ck = load_checkpoint(path, map_location=self.device)
        if _without_steps(ck["config"]) != _without_steps(self.p.to_dict()):
            raise ValueError(f"{path}: --resume with a different config than the checkpoint's; "
                             "use the same --preset/--config as the run you resume (only --steps may change)")
        self.model.load_state_dict(ck["model"])
        self.ema.load_state_dict(ck["ema"])
        self.opt.load_state_dict(ck["optimizer"])
        self.stats = FeatureStats(ck["stats"]["mean"], ck["stats"]["std"])
        self.step, self.history = int(ck["step"]), ck["history"]
        self.gen.set_state(ck["rng"]["train"])
        self.data.set_state(ck["rng"]["data"])
        torch.set_rng_state(ck["rng"]["torch"])
        self.log(f"resumed from {path} at step {self.step}")

    def save(self) -> None:
        if self.rank != 0:
            return
        save_checkpoint(self.out / "last.pt", {
            "config": self.p.to_dict(), "stats": self.stats.state_dict(), "step": self.step,
            "model": self.model.state_dict(), "ema": self.ema.state_dict(), "optimizer": self.opt.state_dict(),
            "rng": {"train": self.gen.get_state(), "data": self.data.get_state(), "torch": torch.get_rng_state()},
            "history": self.history})

    @torch.no_grad()
    def _update_ema(self) -> None:
        d = min(self.p.train.ema_decay, (1 + self.step) / (10 + self.step))
        for e, m in zip(self.ema.parameters(), self.model.parameters()):
            e.lerp_(m, 1 - d)

    def run(self, stop_at: int | None = None) -> dict:
        """Train to ``train.steps`` (or stop early at ``stop_at``, as a kill would; for tests)."""
        tc = self.p.train
        self.out.mkdir(parents=True, exist_ok=True)
        last_loss = self.history["loss"][-1] if self.history["loss"] else float("nan")   # a finished run resumed
        stream = self.data.batches(workers=1)   # made in a worker process, resumable exactly
        with Progress(tc.steps, "train", enabled=self.rank == 0, start=self.step) as bar:
            while self.step < min(tc.steps, stop_at or tc.steps):
                t0 = time.time()
                for g in self.opt.param_groups:
                    g["lr"] = lr_at(self.step, self.p)
                loss, terms = train_step(self.net, next(stream), self.stats, self.p, self.gen, self.device)
                self.opt.zero_grad(set_to_none=True)
                loss.backward()
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), tc.grad_clip)
                self.opt.step()
                self._update_ema()
                self.step += 1
                last_loss = float(loss.detach())
                self.history["step"].append(self.step)
                self.history["loss"].append(last_loss)
                bar.update(1, loss=last_loss, s_per_step=time.time() - t0)
                if self.step % tc.val_every == 0 or self.step == tc.steps:
                    self._validate()
                if self.step % tc.ckpt_every == 0 or self.step == tc.steps:
                    self.save()
        self._plot()
        return {"step": self.step, "loss": last_loss, **(self.history["val"][-1] if self.history["val"] else {})}

    def _validate(self) -> None:
        if self.rank != 0:
            return
        v = validate(self.ema, self.val, self.stats, self.p, self.device)
        self.history["val"].append({"step": self.step, **v})
        self.log(f"step {self.step}: " + json.dumps(v))

    def _plot(self) -> None:
        if self.rank != 0:
            return
        from .plots import save_plot
        curves = {"train loss (running mean)": (self.history["step"], _running_mean(self.history["loss"], 50))}
        save_plot(self.out / "loss.png", curves, title="seqprior training", xlabel="step", ylabel="loss", log_y=True)
        if self.history["val"]:
            keys = [k for k in self.history["val"][0] if k != "step"]
            steps = [v["step"] for v in self.history["val"]]
            save_plot(self.out / "val.png", {k: (steps, [v[k] for v in self.history["val"]]) for k in keys},
                      title="validation", xlabel="step", ylabel="mm")


def _without_steps(config: dict) -> dict:
    return {**config, "train": {k: v for k, v in config["train"].items() if k != "steps"}}


def _running_mean(v: list[float], k: int) -> list[float]:
    out, acc = [], 0.0
    for i, x in enumerate(v):
        acc += x
        if i >= k:
            acc -= v[i - k]
        out.append(acc / min(i + 1, k))
    return out
