"""Look at generated motion: ``python -m seqprior.synthetic --out sheet.png --n 6 --seed 0``.

Draws a contact sheet (one row per window, evenly spaced frames, side or camera view) with
``seqprior.render`` and prints the labels and the plausibility figures."""
from __future__ import annotations

import argparse
import time
from dataclasses import replace

import torch

from ..motion import Motion
from ..rotations import yaw_matrix
from . import SyntheticConfig, SyntheticError, generate, measure_plausibility


def facing_x(motion: Motion) -> Motion:
    """Turn each motion about the vertical so its first frame faces +Z (the side view shows its profile)
    and starts at the origin."""
    fwd = motion.rot[:, 0, 0, :, 2]                                      # (B, 3) pelvis forward at frame 0
    R = yaw_matrix(-torch.atan2(fwd[:, 0], fwd[:, 2]))[:, None]         # (B, 1, 3, 3)
    root = motion.root_pos - motion.root_pos[:, :1] * torch.tensor([1.0, 0.0, 1.0])
    rot = motion.rot.clone()
    rot[:, :, 0] = R @ motion.rot[:, :, 0]
    return replace(motion, root_pos=(R @ root[..., None])[..., 0], rot=rot)


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(prog="python -m seqprior.synthetic", description=__doc__)
    ap.add_argument("--out", required=True, help="PNG file to write")
    ap.add_argument("--n", type=int, default=6, help="windows (rows)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--frames", type=int, default=8, help="frames per row")
    ap.add_argument("--view", choices=("camera", "side"), default="side")
    ap.add_argument("--cell", type=int, default=120, help="cell size in pixels")
    ap.add_argument("--actions", default="", help="comma-separated actions to draw only (default: all)")
    args = ap.parse_args(argv)
    if not args.out.lower().endswith(".png"):
        ap.error(f"--out must end in .png, got {args.out!r}")
    for flag in ("n", "frames", "cell"):
        if getattr(args, flag) < 1:
            ap.error(f"--{flag} must be at least 1, got {getattr(args, flag)}")
    from ..render import contact_sheet, write_png
    cfg = SyntheticConfig()
    if args.actions:
        cfg = SyntheticConfig(actions=tuple((a, 1.0) for a in args.actions.split(",")))
    start = time.perf_counter()
    try:
        motion, labels = generate(args.n, cfg, torch.Generator().manual_seed(args.seed))
    except SyntheticError as e:
        ap.error(str(e))
    elapsed = time.perf_counter() - start
    write_png(args.out, contact_sheet(facing_x(motion), n_frames=args.frames, cell=args.cell, view=args.view))
    for i, label in enumerate(labels):
        print(f"row {i}: {label}")
    print(f"{args.n} windows in {elapsed:.3f} s;",
          ", ".join(f"{k} {v:.4g}" for k, v in measure_plausibility(motion).items()))


if __name__ == "__main__":
    main()
