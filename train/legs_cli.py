"""seqprior-train-legs: train the leg-completion network (``seqprior.leg_completion``) on BVH mocap
and attach it to a prior. Thin: parses flags, fills the config, calls the library."""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

from seqprior import __version__


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="seqprior-train-legs", description="Train the leg-completion network (3D "
                                 "motion with the legs hidden for a span -> the legs) on BVH clips and attach "
                                 "it to a prior checkpoint. Bad input: one line on stderr, exit 2.")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    ap.add_argument("--bvh", type=Path, required=True, help="every .bvh below this folder (retargeted)")
    ap.add_argument("--out", type=Path, required=True, help="run folder: last.pt, config.json")
    ap.add_argument("--steps", type=int, help="total training steps (default: LegTrainConfig.steps, 6000)")
    ap.add_argument("--holdout", default=None, help="comma-separated BVH stems left out "
                    "(default: the benchmark's held-out clips; '' for none)")
    ap.add_argument("--resume", action="store_true", help="continue from OUT/last.pt")
    ap.add_argument("--attach", type=Path, metavar="PRIOR.pt",
                    help="when done, write the network into this prior checkpoint (in place)")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from seqprior.checkpoint import CheckpointError, attach_component, load_checkpoint, require_prior
    from seqprior.leg_completion import (LegTrainConfig, bvh_joint_sequences, train_leg_completer,
                                         validate_leg_completer)
    from train import check_run_paths
    tc = LegTrainConfig()
    try:
        if args.steps is not None and args.steps < 1:
            raise ValueError(f"--steps must be at least 1, got {args.steps}")
        tc = replace(tc, steps=args.steps or tc.steps,
                     holdout=tc.holdout if args.holdout is None else tuple(filter(None, args.holdout.split(","))))
        check_run_paths(args.out, args.bvh, None)
        if args.attach is not None:
            require_prior(load_checkpoint(args.attach), args.attach)      # fail now, not after the training
        seqs, held = bvh_joint_sequences(args.bvh, tc)
        if not seqs:
            raise ValueError(f"{args.bvh}: no clip left for training once the holdout is taken out")
        net = train_leg_completer(seqs, args.out, tc, resume=args.resume, val_seqs=held)
    except (ValueError, CheckpointError) as e:     # DataError is a ValueError; so is resuming another config
        print(f"seqprior-train-legs: {e}", file=sys.stderr)
        return 2
    result = {"steps": tc.steps, "clips": len(seqs), "held_out": len(held), "out": str(args.out / "last.pt")}
    if held:
        result["val_hidden_mm"] = round(validate_leg_completer(net, held, tc), 1)
    print(json.dumps(result))
    if args.attach:
        size = attach_component(args.attach, args.out / "last.pt", "legs")
        print(f"attached the leg-completion network to {args.attach} ({size / 1e6:.1f} MB)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
