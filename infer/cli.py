"""seqprior-infer: 2D keypoints (OpenPose or YOLO-pose folder, COCO-17 or MMPose json, npz) -> 3D motion in
USD or BVH (or joints in npz/json).
Thin: parses flags and calls the library. Bad input: one line on stderr, exit 2, no output file."""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

from seqprior import __version__

DESCRIPTION = ("2D keypoints (OpenPose or YOLO-pose label folder, COCO, AlphaPose or MMPose .json, .npz) -> 3D "
               "skeletal motion in USD or BVH, or joint positions in .npz / .json. Bad input: one line on stderr, "
               "exit 2, and no output file.")


def parse_args(argv=None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="seqprior-infer", description=DESCRIPTION)
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    ap.add_argument("input", type=Path,
                    help="OpenPose or YOLO-pose label folder, COCO, AlphaPose or MMPose .json, or .npz")
    ap.add_argument("-o", "--output", type=Path, required=True, help="OUT.usda|.usd|.usdc|.npz|.json|.bvh")
    ap.add_argument("--image-size", type=int, nargs=2, metavar=("W", "H"),
                    help="image size in pixels (default: camera.json's, else the input's own)")
    ap.add_argument("--focal", type=float, help="focal length in pixels (default: camera.json or a default FOV)")
    ap.add_argument("--pitch", metavar="DEG|auto", help="camera pitch in degrees, > 0 looks up, or 'auto': "
                    "estimated from the feet where they cross a floor in depth, else level (default: "
                    "camera.json's, else level)")
    ap.add_argument("--fps", type=float, help="frame rate (default: the input's, else 30; other rates than 30 are "
                    "reconstructed at 30 and resampled back)")
    ap.add_argument("--method", choices=("prior", "fit"), default="prior",
                    help="prior: the learnt motion prior (default); fit: the per-frame fitting baseline")
    ap.add_argument("--steps", type=int, help="denoising steps (default: 5, ReconstructConfig.steps)")
    ap.add_argument("--seed", type=int, default=0,
                    help="seed of the fit's starting jitter (--method fit); the prior starts its sampling "
                    "from no noise, so its result does not depend on it")
    ap.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto",
                    help="auto: CUDA when available, else the CPU")
    ap.add_argument("--checkpoint", type=Path, help="prior checkpoint (default: the shipped one)")
    ap.add_argument("--preview", type=Path, help="also render FILE.png|.gif|.mp4 of the result over the 2D")
    return ap.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from seqprior.checkpoint import CheckpointError
    from seqprior.inference import (PREVIEW_SUFFIXES, InputError, check_image_size, check_output, parse_pitch,
                                    resolve_camera, run_method, swap_note, write_output, write_preview)
    from seqprior.keypoints import KeypointError, read_keypoints
    from seqprior.render import check_animation_writer
    from seqprior.training import resolve_device
    t0 = time.time()
    try:
        check_output(args.output)
        if args.preview:
            check_output(args.preview, PREVIEW_SUFFIXES, "--preview")
            check_animation_writer(args.preview)
        if args.steps is not None and not 1 <= args.steps <= 1000:
            raise InputError(f"--steps must be between 1 and 1000, got {args.steps}")
        pitch = None if args.pitch is None else parse_pitch(args.pitch)
        for flag, value in (("--fps", args.fps), ("--focal", args.focal)):
            if value is not None and not (value > 0 and math.isfinite(value)):
                raise InputError(f"{flag} must be a positive number, got {value}")
        kp = read_keypoints(args.input, fps=args.fps, image_size=check_image_size(args.image_size))
        camera, camera_note = resolve_camera(args.input, kp, args.image_size, args.focal, pitch)
        device = str(resolve_device(args.device))
        motion = run_method(args.method, kp, camera, args.steps, args.seed,
                            str(args.checkpoint) if args.checkpoint else None, device)
        swaps = swap_note(motion, kp, camera) if args.method == "prior" else ""
        written = write_output(args.output, motion, camera, kp.present())
        if args.preview:
            try:
                write_preview(args.preview, motion, kp, camera)
            except BaseException:              # no output without its preview: nothing half done is left
                for path in written:
                    path.unlink(missing_ok=True)
                raise
    except (InputError, KeypointError, CheckpointError, ValueError, OSError) as e:
        print(f"seqprior-infer: error: {e}", file=sys.stderr)
        return 2
    secs = time.time() - t0
    dur = kp.frames / (kp.fps or 30.0)
    print(f"wrote {', '.join(map(str, written))}: {motion.batch} person(s), {kp.frames} frames, {args.method}, "
          f"{secs:.1f} s ({secs / max(dur, 1e-9):.2f} s per second of motion), {camera_note}{swaps}")
    return 0


def run() -> None:
    """The console entry point: ``main``, then exit without tearing the interpreter down. Every output
    is written and closed by then; what the teardown does (collecting torch's and USD's objects one by
    one) took 0.3-0.45 s per run, about a seventh of a 40 s clip's whole reconstruction."""
    code = main()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


if __name__ == "__main__":
    run()
