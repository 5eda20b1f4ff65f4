"""seqprior-train: train the motion prior. Thin: parses flags, fills the configs, calls the library."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from seqprior import __version__


def parse_args(argv=None) -> argparse.Namespace:
    from seqprior.config import PRESET_NAMES
    ap = argparse.ArgumentParser(prog="seqprior-train", description="Train the motion prior on synthetic motion "
                                 "(and your own BVH mocap with --bvh). Bad input: one line on stderr, exit 2.")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--preset", choices=PRESET_NAMES, default=None, help="named config (default: small)")
    src.add_argument("--config", type=Path, help="JSON config: {'preset': ..., 'model': {...}, 'train': {...}, ...}")
    ap.add_argument("--out", type=Path, required=True, help="run folder: last.pt, loss.png, log")
    ap.add_argument("--steps", type=int, help="total training steps (overrides the config)")
    ap.add_argument("--bvh", type=Path, help="mix in every .bvh below this folder (retargeted)")
    ap.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                    help="auto: CUDA when available, else the CPU")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--init", type=Path, help="fine-tune: start from this checkpoint's weights (same model config)")
    ap.add_argument("--export", type=Path, help="also write a small inference checkpoint (fp16 EMA) here")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from seqprior.checkpoint import export_weights
    from seqprior.config import get_preset, load_config, with_overrides
    from seqprior.training import Trainer
    from train import check_run_paths
    try:
        preset = load_config(args.config) if args.config else get_preset(args.preset or "small")
        check_run_paths(args.out, args.bvh, args.init)
        if args.export is not None and args.export.is_dir():
            raise ValueError(f"{args.export}: --export is a folder, not a checkpoint file")
        preset = with_overrides(preset, train={"steps": args.steps} if args.steps is not None else {},
                                data={"bvh_dir": str(args.bvh.resolve())} if args.bvh else {})
        trainer = Trainer(preset, args.out, device=args.device, resume=args.resume, init=args.init)
    except ValueError as e:
        print(f"seqprior-train: {e}", file=sys.stderr)
        return 2
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "config.json").write_text(json.dumps(preset.to_dict(), indent=1))
    result = trainer.run()
    print(json.dumps(result))
    if args.export and trainer.rank == 0:
        size = export_weights(args.out / "last.pt", args.export)
        print(f"exported {args.export} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
