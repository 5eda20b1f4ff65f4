"""seqprior-train-lifter: train the lifter (2D -> root-relative 3D joints) and attach it to a prior.
Thin: parses flags, fills the configs, calls the library."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from seqprior import __version__


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="seqprior-train-lifter", description="Train the lifter (2D -> root-relative "
                                 "3D joints) and attach it to a prior checkpoint. Bad input: one line on stderr, exit 2.")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    ap.add_argument("--config", type=Path, help="JSON: {'lifter': {...}, 'train': {...}, 'data': {...}}")
    ap.add_argument("--out", type=Path, required=True, help="run folder: last.pt, log")
    ap.add_argument("--steps", type=int, help="total training steps (overrides the config)")
    ap.add_argument("--bvh", type=Path, help="mix in every .bvh below this folder (retargeted)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--init", type=Path, metavar="CKPT",
                    help="fine-tune: start from the lifter in this lifter run or prior checkpoint")
    ap.add_argument("--attach", type=Path, metavar="PRIOR.pt",
                    help="when done, write the lifter into this prior checkpoint (in place)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from dataclasses import replace
    from seqprior.checkpoint import CheckpointError, load_checkpoint, require_prior
    from seqprior.lifter_training import LifterRun, LifterTrainer, attach_lifter, load_lifter_run
    from train import check_run_paths
    try:
        run = load_lifter_run(args.config) if args.config else LifterRun()
        check_run_paths(args.out, args.bvh, args.init)
        if args.attach is not None:
            require_prior(load_checkpoint(args.attach), args.attach)      # fail now, not after the training
        run = replace(run, train=replace(run.train, steps=args.steps if args.steps is not None else run.train.steps),
                      data=replace(run.data, bvh_dir=str(args.bvh.resolve())) if args.bvh else run.data)
        trainer = LifterTrainer(run, args.out, resume=args.resume, init=args.init)
    except (ValueError, CheckpointError) as e:
        print(f"seqprior-train-lifter: {e}", file=sys.stderr)
        return 2
    (args.out / "config.json").parent.mkdir(parents=True, exist_ok=True)
    (args.out / "config.json").write_text(json.dumps(run.to_dict(), indent=1))
    print(json.dumps(trainer.run()))
    if args.attach:
        size = attach_lifter(args.attach, args.out / "last.pt")
        print(f"attached the lifter to {args.attach} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
