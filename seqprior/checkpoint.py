"""Self-describing checkpoints: weights + config dict + schema version, loaded with weights_only=True."""
from __future__ import annotations

from pathlib import Path

import torch

from .files import atomic_write

SCHEMA_VERSION = 1
KIND = "seqprior-prior"


class CheckpointError(ValueError):
    pass


def save_checkpoint(path: str | Path, payload: dict) -> None:
    """Atomic write (temp file then rename) of a dict of tensors / plain values."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, lambda tmp: torch.save({"schema_version": SCHEMA_VERSION, "kind": KIND, **payload}, tmp))


def load_checkpoint(path: str | Path, map_location="cpu") -> dict:
    """Load and check the schema. Raises CheckpointError with the file name on any problem."""
    try:
        ck = torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise CheckpointError(f"{path}: checkpoint not found") from None
    except Exception as e:  # noqa: BLE001 - a corrupt file gives many exception types
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(e).__name__})") from None
    if not isinstance(ck, dict) or ck.get("kind") != KIND:
        raise CheckpointError(f"{path}: not a seqprior checkpoint")
    if ck.get("schema_version") != SCHEMA_VERSION:
        raise CheckpointError(f"{path}: schema version {ck.get('schema_version')} (this seqprior reads {SCHEMA_VERSION})")
    return ck


def require_prior(ck: dict, path) -> dict:
    """A loaded checkpoint's config if it holds a prior (model config, weights, feature statistics),
    else CheckpointError naming what it is."""
    config = ck.get("config") if isinstance(ck.get("config"), dict) else {}
    if "model" not in config or not (ck.get("ema") or ck.get("model")) or "stats" not in ck:
        what = " but a lifter run's (attach it to a prior: seqprior-train-lifter --attach)" if "lifter" in config \
            else ""
        raise CheckpointError(f"{path}: not a prior checkpoint{what}")
    return config


def load_component(entry: dict, module_cls, config_cls, where, what: str):
    """A network (``module_cls(config)``) from its checkpoint entry ``{"config": dict, "weights": state
    dict}`` (fp16 weights back to fp32): the lifter's, the leg-completion network's."""
    from .config import from_dict
    net = module_cls(from_dict(config_cls, entry["config"]))
    try:
        net.load_state_dict({k: v.float() if v.is_floating_point() else v for k, v in entry["weights"].items()})
    except RuntimeError:
        raise CheckpointError(f"{where}: {what} weights do not match its config") from None
    return net


def attach_component(prior_path: str | Path, run_path: str | Path, key: str, dst: str | Path | None = None,
                     half: bool = True) -> int:
    """Write a prior checkpoint that carries the ``key`` entry (``{"config", "weights"}``: "lifter",
    "legs") of a training run's checkpoint, its weights fp16 if ``half``, to ``dst`` (default: over
    ``prior_path``, atomically). Returns the file size in bytes."""
    prior, run = load_checkpoint(prior_path), load_checkpoint(run_path)
    if key not in run:
        raise ValueError(f"{run_path}: no {key} in this checkpoint")
    w = {k: (v.half() if half and v.is_floating_point() else v) for k, v in run[key]["weights"].items()}
    prior[key] = {"config": run[key]["config"], "weights": w, "step": run.get("step")}
    dst = Path(dst or prior_path)
    save_checkpoint(dst, {k: v for k, v in prior.items() if k not in ("schema_version", "kind")})
    return dst.stat().st_size


def export_weights(src: str | Path, dst: str | Path, half: bool = True) -> int:
    """A small inference checkpoint from a training one: EMA weights (fp16 if ``half``), config, stats,
    step and validation history; no optimiser. Returns the file size in bytes."""
    ck = load_checkpoint(src)
    ema = {k: (v.half() if half and v.is_floating_point() else v) for k, v in ck["ema"].items()}
    keep = {k: ck[k] for k in ("config", "stats", "step", "history") if k in ck}
    save_checkpoint(dst, {**keep, "ema": ema})
    return Path(dst).stat().st_size
