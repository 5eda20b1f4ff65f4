"""Training the lifter (``seqprior.lifter``) on the prior's data pipeline, and attaching it to a prior.

A lifter run is its own small config file: ``{"lifter": {...}, "train": {...}, "data": {...}}``, each
section optional, overriding ``LifterRun``'s defaults field by field (the data section overrides the
``small`` preset's DataConfig). Checkpoints are self-describing like the prior's, and resumable.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch.optim.swa_utils import AveragedModel

from .checkpoint import load_checkpoint, save_checkpoint
from .lifter import Lifter, LifterConfig, lifter_loss, load_lifter
from .losses import fk_features
from .progress import Progress
from .training import _without_steps


@dataclass(frozen=True)
class LifterTrainConfig:
    steps: int = 4000
    lr: float = 1e-3
    min_lr_ratio: float = 0.05       # cosine decay to lr * min_lr_ratio
    warmup: int = 200
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    hidden_weight: float = 1.0       # loss weight of joints whose keypoints are hidden (1 = plain MPJPE)
    stats_batches: int = 8           # batches for the 2D normalisation statistics
    val_every: int = 1000
    val_windows: int = 64
    ckpt_every: int = 200
    seed: int = 0
    average_from: int = 0            # > 0: the lifter validated, saved and attached is the running mean of
                                     # the weights after every step from this one on (stochastic weight
                                     # averaging, Izmailov et al. 2018: a flatter optimum than the last
                                     # step's, at no cost at test time); 0: the last step's weights

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"train steps must be at least 1, got {self.steps}")
        if self.average_from < 0:
            raise ValueError(f"average_from must be 0 (off) or a step, got {self.average_from}")


def _default_data():
    from .config import get_preset
    return get_preset("small").data


@dataclass(frozen=True)
class LifterRun:
    lifter: LifterConfig = field(default_factory=LifterConfig)
    train: LifterTrainConfig = field(default_factory=LifterTrainConfig)
    data: object = field(default_factory=_default_data)     # seqprior.data.DataConfig

    def to_dict(self) -> dict:
        return {"lifter": asdict(self.lifter), "train": asdict(self.train), "data": asdict(self.data)}

    @classmethod
    def from_dict(cls, d: dict) -> "LifterRun":
        from .config import _override
        base = cls()
        if not isinstance(d, dict):
            raise ValueError("lifter config: expected a JSON object ({\"lifter\": {...}, \"train\": {...}, ...})")
        unknown = set(d) - {"lifter", "train", "data"}
        if unknown:
            raise ValueError(f"lifter config: unknown sections {sorted(unknown)}")
        return cls(**{k: _override(getattr(base, k), d.get(k, {})) for k in ("lifter", "train", "data")})


def load_lifter_run(path: str | Path) -> LifterRun:
    try:
        return LifterRun.from_dict(json.loads(Path(path).read_text()))
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read lifter config ({e})") from None


def lifter_lr(step: int, tc: LifterTrainConfig) -> float:
    """Linear warm-up, then cosine decay to ``lr * min_lr_ratio`` (any config with lr, warmup, steps and
    min_lr_ratio: the leg-completion network's too)."""
    warm = min(1.0, (step + 1) / max(1, tc.warmup))
    frac = min(1.0, step / max(1, tc.steps))
    return tc.lr * warm * (tc.min_lr_ratio + (1 - tc.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * frac)))


def lifter_weights(batch, hidden_weight: float) -> torch.Tensor | None:
    """Per-joint loss weights (B, T, 22): ``hidden_weight`` where a joint's keypoints are hidden, 1
    where seen, in between as seen in part (``reconstruct.joint_visibility``); None for weight 1."""
    if hidden_weight == 1.0:
        return None
    from .reconstruct import joint_visibility
    return hidden_weight + (1 - hidden_weight) * joint_visibility(batch.vis.clamp(0, 1))


def lifter_targets(batch) -> torch.Tensor:
    """Root-relative joints (B, T, 22, 3) of a training batch's clean motion."""
    pos = fk_features(batch.x0, batch.scales)[0]
    return pos - pos[..., :1, :]


@torch.no_grad()
def validate_lifter(model: Lifter, batches: dict) -> dict:
    """Root-relative MPJPE (mm) of the lifter on validation batches, per source."""
    model.eval()
    out = {}
    for name, group in batches.items():
        errs = [float(lifter_loss(model(b.rays, b.vis), lifter_targets(b))) * 1000 for b in group]
        out[f"val_{name}_mpjpe_mm"] = sum(errs) / len(errs)
    model.train()
    return out


class LifterTrainer:
    """Model, optimiser, data and RNG state of a lifter run; ``run()`` trains to ``train.steps``."""

    def __init__(self, run: LifterRun, out_dir: str | Path, resume: bool = False, log=print,
                 init: str | Path | None = None):
        from .data import TrainingData, validation_batches
        self.r, self.out, self.log = run, Path(out_dir), log
        tc = run.train
        torch.manual_seed(tc.seed)
        self.model = Lifter(run.lifter)
        self.opt = torch.optim.AdamW(self.model.parameters(), lr=tc.lr, weight_decay=tc.weight_decay)
        self.data = TrainingData(run.data, seed=tc.seed + 1)
        self.step, self.history = 0, {"step": [], "loss": [], "val": []}
        self.averaged: AveragedModel | None = None        # the running mean of the weights (average_from)
        if resume and (self.out / "last.pt").exists():
            self._load(self.out / "last.pt")
        elif init is not None:
            self._init_from(init)
        else:
            stats = [self.data.batch(torch.Generator().manual_seed(12345 + i)) for i in range(tc.stats_batches)]
            self.model.set_condition_stats(torch.cat([b.rays for b in stats]), torch.cat([b.vis for b in stats]))
        self.val = validation_batches(run.data, tc.val_windows, seed=987654)

    def _init_from(self, path: str | Path) -> None:
        """Start from the weights (and 2D statistics) of a lifter run or of a prior carrying a lifter:
        fine-tuning, with a fresh optimiser and schedule."""
        ck = load_checkpoint(path)
        if "lifter" not in ck:
            raise ValueError(f"{path}: no lifter in this checkpoint")
        from .config import from_dict
        if from_dict(LifterConfig, ck["lifter"]["config"]) != self.r.lifter:
            raise ValueError(f"{path}: its lifter config differs from this run's lifter section")
        self.model.load_state_dict(load_lifter(ck["lifter"], path).state_dict())
        self.log(f"initialised from {path}")

    def _load(self, path: Path) -> None:
        ck = load_checkpoint(path)
        if _without_steps(ck["config"]) != _without_steps(self.r.to_dict()):
            raise ValueError(f"{path}: --resume with a different lifter config (only steps may change)")
        self.model.load_state_dict(ck.get("train_weights", ck["lifter"]["weights"]))
        count = int(ck.get("averaged_count", 0))
        if count:
            self.averaged = AveragedModel(self.model)
            self.averaged.module.load_state_dict(ck["lifter"]["weights"])
            self.averaged.n_averaged.fill_(count)
        self.opt.load_state_dict(ck["optimizer"])
        self.step, self.history = int(ck["step"]), ck["history"]
        self.data.set_state(ck["rng"]["data"])
        torch.set_rng_state(ck["rng"]["torch"])
        self.log(f"resumed from {path} at step {self.step}")

    @property
    def lifter(self) -> Lifter:
        """The run's answer: the averaged weights once averaging has begun, else the last step's."""
        return self.averaged.module if self.averaged is not None else self.model

    @property
    def averaged_count(self) -> int:
        """How many steps' weights the running mean holds (0 before ``average_from``)."""
        return int(self.averaged.n_averaged) if self.averaged is not None else 0

    def _average_in(self) -> None:
        """Fold the current weights into the running mean (every step from ``average_from`` on)."""
        if self.averaged is None:
            self.averaged = AveragedModel(self.model)
        self.averaged.update_parameters(self.model)

    def save(self) -> None:
        save_checkpoint(self.out / "last.pt", {
            "config": self.r.to_dict(), "step": self.step, "history": self.history,
            "lifter": {"config": self.r.lifter.to_dict(), "weights": self.lifter.state_dict()},
            "train_weights": self.model.state_dict(), "averaged_count": self.averaged_count,
            "optimizer": self.opt.state_dict(),
            "rng": {"data": self.data.get_state(), "torch": torch.get_rng_state()}})

    def run(self, stop_at: int | None = None) -> dict:
        """Train to ``train.steps`` (or stop at ``stop_at``, as a kill would; for tests)."""
        tc = self.r.train
        self.out.mkdir(parents=True, exist_ok=True)
        stream = self.data.batches(workers=1)
        loss = self.history["loss"][-1] if self.history["loss"] else float("nan")   # a finished run resumed
        with Progress(tc.steps, "lifter", start=self.step) as bar:
            while self.step < min(tc.steps, stop_at or tc.steps):
                t0 = time.time()
                for g in self.opt.param_groups:
                    g["lr"] = lifter_lr(self.step, tc)
                b = next(stream)
                value = lifter_loss(self.model(b.rays, b.vis), lifter_targets(b), lifter_weights(b, tc.hidden_weight))
                self.opt.zero_grad(set_to_none=True)
                value.backward()
                torch.nn.utils.clip_grad_norm_(self.model.parameters(), tc.grad_clip)
                self.opt.step()
                self.step += 1
                if tc.average_from and self.step >= tc.average_from:
                    self._average_in()
                loss = float(value.detach())
                self.history["step"].append(self.step)
                self.history["loss"].append(loss)
                bar.update(1, loss_mm=loss * 1000, s_per_step=time.time() - t0)
                if self.step % tc.val_every == 0 or self.step == tc.steps:
                    v = validate_lifter(self.lifter, self.val)
                    self.history["val"].append({"step": self.step, **v})
                    self.log(f"step {self.step}: " + json.dumps(v))
                if self.step % tc.ckpt_every == 0 or self.step == tc.steps:
                    self.save()
        return {"step": self.step, "loss": loss, **(self.history["val"][-1] if self.history["val"] else {})}


def attach_lifter(prior_path: str | Path, lifter_path: str | Path, dst: str | Path | None = None,
                  half: bool = True) -> int:
    """Write a prior checkpoint that carries the lifter of a lifter run (fp16 if ``half``), to ``dst``
    (default: over ``prior_path``, atomically). Returns the file size in bytes."""
    from .checkpoint import attach_component
    return attach_component(prior_path, lifter_path, "lifter", dst, half)
