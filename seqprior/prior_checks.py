"""Measured quality of a prior's unconditional samples and inpainting (issue-level checks, not tests):
``python -m seqprior.prior_checks [--checkpoint FILE] [--n 16] [--frames 120]``.

Prints: lowest foot height (grounding), stance-foot sliding, determinism for a seed, inpainting's
error on known frames and the largest per-frame move where known and generated frames meet (and by
how much it exceeds the moves of the frames around it), and the
wall time of one 120-frame sample.
"""
from __future__ import annotations

import argparse
import json
import time

import torch

from .checkpoint import CheckpointError
from .ground import CONTACT_JOINTS, foot_clearance, motion_contacts
from .motion import Motion
from .prior import Prior


def sample_quality(motion: Motion) -> dict:
    """Grounding and foot sliding of world-frame motions (ground y = 0)."""
    pos = motion.fk()[0]                                                       # (B, T, J, 3)
    feet = pos[:, :, CONTACT_JOINTS]
    sole = feet[..., 1] - foot_clearance(motion.scales).reshape(-1, 1, 4)      # height above ground
    contact = motion_contacts(pos, motion.scales, motion.fps) > 0.5            # from height and speed
    low = sole < 0.05                                                           # a planted foot (by height)
    v = (feet[:, 1:, :, [0, 2]] - feet[:, :-1, :, [0, 2]]).norm(dim=-1) * motion.fps
    stance = low[:, 1:] & low[:, :-1]
    return {"lowest_foot_m": float(sole.min()), "stance_slide_m_per_s": float(v[stance].mean()) if stance.any() else 0.0,
            "contact_fraction": float(contact.float().mean())}


def inpaint_quality(prior: Prior, motion: Motion, seed: int) -> dict:
    """Keep the first and last quarter of each motion, generate the middle."""
    T = motion.frames
    known = torch.zeros(T, dtype=torch.bool)
    known[: T // 4] = known[-T // 4:] = True
    errs, jumps, excess = [], [], []
    for b in range(motion.batch):
        src = motion[b]
        out = prior.inpaint(src, known, seed=seed)
        p, q = out.joint_positions(), src.joint_positions()
        errs.append(float((p[known] - q[known]).norm(dim=-1).max()))
        step = (p[1:] - p[:-1]).norm(dim=-1).amax(-1)                            # (T-1,) largest joint move
        seams = [T // 4 - 1, T - T // 4 - 1]
        jumps.append(float(step[seams].max()))
        # a jump is a move beyond what the motion does anyway around the seam (its neighbouring frames)
        around = torch.stack([step[[s - 2, s - 1, s + 1, s + 2]].max() for s in seams])
        excess.append(float((step[seams] - around).clamp(min=0).max()))
    return {"inpaint_known_max_err_m": max(errs), "inpaint_seam_max_jump_m": max(jumps),
            "inpaint_seam_max_excess_m": max(excess)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m seqprior.prior_checks", description=__doc__)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--n", type=int, default=16)
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.n < 1 or args.frames < 1:
        ap.error(f"--n and --frames must be at least 1, got {args.n} and {args.frames}")
    try:
        prior = Prior.load(args.checkpoint)
    except CheckpointError as e:
        ap.error(str(e))
    samples = prior.sample(frames=args.frames, n=args.n, seed=args.seed)
    again = prior.sample(frames=args.frames, n=args.n, seed=args.seed)
    t0 = time.perf_counter()
    prior.sample(frames=120, n=1, seed=args.seed + 1)
    secs = time.perf_counter() - t0
    out = {**sample_quality(samples), "deterministic": bool(torch.equal(samples.features(), again.features())),
           "sample_120_frames_s": secs, **inpaint_quality(prior, samples[: min(4, args.n)], args.seed)}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
