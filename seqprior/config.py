"""Configs and the preset registry. One frozen dataclass per component; a preset bundles them.

Config files are JSON: ``{"preset": "small", "model": {...}, "train": {...}, ...}`` where every section
is optional and overrides the named preset field by field (unknown keys are an error, not ignored).
"""
from __future__ import annotations

import dataclasses
import json
import types
import typing
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from .diffusion import DiffusionConfig
from .losses import LossWeights
from .model import ModelConfig


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 20000
    lr: float = 4e-4
    min_lr_ratio: float = 0.05        # cosine decay to lr * min_lr_ratio
    warmup: int = 300
    weight_decay: float = 0.01
    grad_clip: float = 1.0
    ema_decay: float = 0.999
    p_drop_2d: float = 0.15           # classifier-free: train unconditional too
    p_known: float = 0.3              # known-3D inpainting condition present
    time_power: float = 1.0           # t = 1 - (1 - u)^time_power: > 1 trains more at high noise, where
                                      # the pose is read from the 2D alone (1 = uniform)
    val_every: int = 1000
    val_windows: int = 64
    ckpt_every: int = 200
    seed: int = 0
    stats_windows: int = 1024         # windows used for the feature normalisation statistics
    loss: LossWeights = field(default_factory=LossWeights)

    def __post_init__(self):
        if self.steps < 1:
            raise ValueError(f"train steps must be at least 1, got {self.steps}")


def _data_config_type():
    from .data import DataConfig  # the data pipeline pulls in the generators: import late
    return DataConfig


@dataclass(frozen=True)
class Preset:
    model: ModelConfig
    diffusion: DiffusionConfig
    train: TrainConfig
    data: typing.Any  # seqprior.data.DataConfig

    def to_dict(self) -> dict:
        return {"model": asdict(self.model), "diffusion": asdict(self.diffusion),
                "train": asdict(self.train), "data": asdict(self.data)}

    @classmethod
    def from_dict(cls, d: dict) -> "Preset":
        return cls(model=from_dict(ModelConfig, d["model"]), diffusion=from_dict(DiffusionConfig, d["diffusion"]),
                   train=from_dict(TrainConfig, d["train"]), data=from_dict(_data_config_type(), d["data"]))


def from_dict(cls, d: dict):
    """Build a (nested) frozen dataclass from a plain dict; unknown keys raise ValueError."""
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = set(d) - names
    if unknown:
        raise ValueError(f"{cls.__name__}: unknown config keys {sorted(unknown)}")
    kwargs = {}
    for k, v in d.items():
        tp = hints[k]
        if dataclasses.is_dataclass(tp) and isinstance(v, dict):
            v = from_dict(tp, v)
        elif isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        _check_type(cls, k, tp, v)
        kwargs[k] = v
    return cls(**kwargs)


_SIMPLE = {int: lambda v: isinstance(v, int) and not isinstance(v, bool),
           float: lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
           bool: lambda v: isinstance(v, bool), str: lambda v: isinstance(v, str),
           tuple: lambda v: isinstance(v, tuple), type(None): lambda v: v is None}


def _check_type(cls, key: str, tp, v) -> None:
    """A config value of the field's kind (int, float, bool, str, tuple, or None where the field allows it;
    other annotations are not checked), else ValueError naming the field: a "10" for steps fails here,
    in one line, not deep in the training."""
    kinds = typing.get_args(tp) if typing.get_origin(tp) in (typing.Union, getattr(types, "UnionType", None)) \
        else (tp,)
    kinds = [typing.get_origin(k) or k for k in kinds]
    if all(k in _SIMPLE for k in kinds) and not any(_SIMPLE[k](v) for k in kinds):
        names = " or ".join("null" if k is type(None) else k.__name__ for k in kinds)
        raise ValueError(f"{cls.__name__}.{key}: expected {names}, got {v!r}")


def _override(obj, d: dict):
    cur = asdict(obj)
    for k, v in d.items():
        if k not in cur:
            raise ValueError(f"{type(obj).__name__}: unknown config key {k!r}")
        cur[k] = {**cur[k], **v} if isinstance(cur[k], dict) and isinstance(v, dict) else v
    return from_dict(type(obj), cur)


def _presets() -> dict[str, Preset]:
    DataConfig = _data_config_type()
    tiny = Preset(ModelConfig(frames=16, patch=2, width=32, depth=2, heads=2),
                  DiffusionConfig(sample_steps=4),
                  TrainConfig(steps=30, warmup=5, val_every=15, val_windows=4, ckpt_every=10, stats_windows=32),
                  DataConfig(frames=16, batch_size=8))
    small = Preset(ModelConfig(), DiffusionConfig(), TrainConfig(), DataConfig(frames=64, batch_size=32))
    base = Preset(ModelConfig(width=384, depth=8, heads=6), DiffusionConfig(),
                  TrainConfig(steps=200000, lr=2e-4, ckpt_every=1000, val_every=5000, stats_windows=4096),
                  DataConfig(frames=64, batch_size=128))
    return {"tiny": tiny, "small": small, "base": base}


PRESET_NAMES = ("tiny", "small", "base")


def get_preset(name: str) -> Preset:
    presets = _presets()
    if name not in presets:
        raise ValueError(f"unknown preset {name!r}; choose from {', '.join(PRESET_NAMES)}")
    return presets[name]


def load_config(path: str | Path) -> Preset:
    """A JSON config file: an optional base ``preset`` plus per-section overrides."""
    try:
        d = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"{path}: cannot read config ({e})") from None
    if not isinstance(d, dict):
        raise ValueError(f"{path}: a config is a JSON object ({{\"preset\": ..., \"train\": {{...}}, ...}})")
    base = get_preset(d.pop("preset", "small"))
    unknown = set(d) - {"model", "diffusion", "train", "data"}
    if unknown:
        raise ValueError(f"{path}: unknown config sections {sorted(unknown)}")
    return Preset(**{k: _override(getattr(base, k), d.get(k, {})) for k in ("model", "diffusion", "train", "data")})


def with_overrides(p: Preset, **sections: dict) -> Preset:
    """Explicit field overrides, e.g. ``with_overrides(p, train={"steps": 10})``."""
    return replace(p, **{k: _override(getattr(p, k), v) for k, v in sections.items() if v})
