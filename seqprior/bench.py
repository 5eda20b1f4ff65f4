"""Benchmark: both methods side by side on the same cases. ``python -m seqprior.bench [--quick]``.

Cases: held-out synthetic clips (``seqprior.synthetic``, seeds training never draws) and every clip of
a BVH folder (the 2D from the source skeleton's own joints, see ``mocap_markers``), each before a
random static camera, projected, then corrupted per scenario. Methods are plain callables
``(Keypoints, Camera) -> Motion`` (world frame); the prior joins when a checkpoint exists. Writes
``OUT/results.json``, ``OUT/results.md`` and ``OUT/plot_steps.png`` / ``OUT/plot_scaling.png``.
"""
from __future__ import annotations

import argparse
import json
import math
import resource
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable

import numpy as np
import torch
from torch import Tensor

from . import __version__, metrics, observations as obs
from .bvh import BVHError, bvh_forward_kinematics, read_bvh
from .files import check_writable
from .camera import Camera
from .ground import CONTACT_JOINTS, foot_clearance, foot_contacts
from .keypoint_formats import CANONICAL, FORMATS, convention_shifts, load_format, marker_positions
from .keypoints import Keypoints
from .mocap_markers import LIMB_JOINTS, source_feet, source_keypoints, source_limb_joints
from .motion import Motion
from .rotations import yaw_matrix
from .skeleton import JOINT_NAMES

FPS = 30.0
FORMAT = "body25"
LIMB_IDS = [JOINT_NAMES.index(n) for n in LIMB_JOINTS]
SCENARIOS = ("clean", "legs_hidden", "missing_frames", "heavy_noise")
METHODS = ("prior", "fit")
DEFAULT_BVH = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "cmu"
Method = Callable[[Keypoints, Camera], Motion]


@dataclass
class Clip:
    """Ground truth of one clip in a camera's gravity-view frame. markers (T, K, 3) of keypoint format
    ``keypoint_format``, limbs (T, 12, 3), feet (T, 4, 3) in contact order; ground_y the ground height
    (-camera height)."""
    name: str
    markers: Tensor
    limbs: Tensor
    feet: Tensor
    cam: Camera
    ground_y: float
    fps: float = FPS
    keypoint_format: str = FORMAT


@dataclass
class Case:
    """One clip under one scenario: the keypoints a method sees and what was hidden (T, 12) bool."""
    clip: Clip
    scenario: str
    kp: Keypoints
    hidden: Tensor


# ------------------------------------------------------------------------------------------- cases

CAMERA_HEIGHTS = (1.0, 1.6)      # metres: the benchmark's cameras (``--camera-height``)


def place_camera(points: Tensor, gen: torch.Generator, width: int = 1920, height: int = 1080,
                 margin: float = 20.0, heights: tuple[float, float] = CAMERA_HEIGHTS) -> tuple[Tensor, Camera, float]:
    """A random static camera before a clip. points (T, N, 3) world (ground y = 0) -> the points in
    the camera's gravity-view frame, the Camera and the ground height there. Heading uniform,
    height in ``heights`` (1-1.6 m), 3.5-6 m from the path's centre (further back if the clip would leave the
    image, with a margin, or come closer than 1.5 m), focal 1.2 x the diagonal, pitched to the body's centre."""
    u = lambda lo, hi: lo + (hi - lo) * float(torch.rand((), generator=gen))  # noqa: E731
    heading, cam_h, dist = u(-math.pi, math.pi), u(*heights), u(3.5, 6.0)
    focal = 1.2 * math.hypot(width, height)
    X = points.double() @ yaw_matrix(torch.tensor(heading, dtype=torch.float64)).T
    centre = X.reshape(-1, 3).mean(0)
    for d in np.arange(dist, 30.0, 0.25):
        gv = X - torch.tensor([centre[0], cam_h, centre[2] - d], dtype=X.dtype)
        cam = Camera.from_image(width, height, focal, pitch=math.atan2(float(centre[1]) - cam_h, d))
        uv, z = cam.project(gv)
        inside = (uv[..., 0] > margin) & (uv[..., 0] < width - margin) & \
                 (uv[..., 1] > margin) & (uv[..., 1] < height - margin)
        if (z > 1.5).all() and inside.all():
            break
    return gv.float(), cam, -cam_h


def _split_gt(gv: Tensor, sizes: list[int]) -> list[Tensor]:
    return list(torch.split(gv, sizes, dim=1))


def keypoint_shift(on_joints: bool) -> Tensor | None:
    """Where the 2D keypoints sit: None for our detector-like markers (hips above and outside the
    hip joints), else (25, 3) moving the hips, neck, heels and toes onto their joints, as a converter
    from mocap puts them (``keypoint_formats.CONVENTION_GROUPS``)."""
    return convention_shifts().sum(0) if on_joints else None


def bvh_clip(path: Path, max_seconds: float, gen: torch.Generator, fps: float = FPS,
             heights: tuple[float, float] = CAMERA_HEIGHTS, on_joints: bool = False, fmt_name: str = FORMAT) -> Clip:
    """A BVH clip resampled to ``fps`` (nearest frames), at most ``max_seconds`` from its middle, its
    keypoints in format ``fmt_name``; ``on_joints``: those as ``keypoint_shift`` says."""
    clip = read_bvh(path)
    pos, glob = bvh_forward_kinematics(clip)
    n = int(round(clip.frames / clip.fps * fps))
    keep = min(n, int(round(max_seconds * fps)))
    t = (torch.arange(keep) + (n - keep) // 2) / fps
    idx = (t * clip.fps).round().long().clamp(max=clip.frames - 1)
    pos, glob = pos[idx], glob[idx]
    parts = [source_keypoints(pos, clip.names, fmt_name, glob, keypoint_shift(on_joints)),
             source_limb_joints(pos, clip.names), source_feet(pos, clip.names)]
    gv, cam, ground = place_camera(torch.cat(parts, 1), gen, heights=heights)
    markers, limbs, feet = _split_gt(gv, [p.shape[1] for p in parts])
    return Clip(path.stem, markers, limbs, feet, cam, ground, fps, fmt_name)


def synthetic_clips(n: int, seconds: float, seed: int, gen: torch.Generator, fps: float = FPS,
                    heights: tuple[float, float] = CAMERA_HEIGHTS, on_joints: bool = False,
                    fmt_name: str = FORMAT) -> list[Clip]:
    """Held-out procedural clips (``seqprior.synthetic``; generator seeded in the validation stream),
    made at 30 fps and resampled to ``fps``; ``on_joints`` and the format as in ``bvh_clip``."""
    from .data import VALIDATION_SEED_OFFSET
    from .motion import resample_motion
    from .synthetic import SyntheticConfig, generate
    g = torch.Generator().manual_seed(VALIDATION_SEED_OFFSET + 77_000 + seed)
    motion = generate(n, SyntheticConfig(frames=int(round(seconds * FPS)), fps=FPS), g)[0]
    motion = motion if fps == FPS else resample_motion(motion, fps)
    pos, glob = motion.fk()
    fmt, shift = load_format(fmt_name), keypoint_shift(on_joints)
    if shift is not None:                          # per keypoint of the format; none where it has no slot
        shift = torch.stack([shift[s] if s >= 0 else shift.new_zeros(3) for s in fmt.slots])
    markers = marker_positions(pos, glob, fmt, motion.scales[:, :1].expand(-1, pos.shape[1]), shift)
    out = []
    for i in range(n):
        parts = [markers[i], pos[i][:, LIMB_IDS], pos[i][:, CONTACT_JOINTS]]
        gv, cam, ground = place_camera(torch.cat(parts, 1).detach(), gen, heights=heights)
        m, limbs, feet = _split_gt(gv, [p.shape[1] for p in parts])
        out.append(Clip(f"synthetic_{seed}_{i}", m, limbs, feet, cam, ground, fps, fmt_name))
    return out


def _limb_keypoint_ids(fmt_name: str) -> list[list[int]]:
    """Per limb joint (LIMB_JOINTS order), the format's keypoint(s) in its canonical slot (LHip for
    left_hip, ...; the hip keypoints ride on the pelvis, so the slot, not the joint, names them)."""
    fmt = load_format(fmt_name)
    side = {"left": "L", "right": "R"}
    slots = [CANONICAL.index(side[n.split("_")[0]] + n.split("_")[1].capitalize()) for n in LIMB_JOINTS]
    return [[k for k, s in enumerate(fmt.slots) if s == slot] for slot in slots]


def make_case(clip: Clip, scenario: str, seed: int) -> Case:
    """Project the clip's markers and corrupt them per scenario (seeded)."""
    g = torch.Generator().manual_seed(seed)
    fmt = load_format(clip.keypoint_format)
    uv, z = clip.cam.project(clip.markers)
    kp = torch.cat([uv, torch.full_like(uv[..., :1], 0.9)], -1)[None]          # (1, T, K, 3)
    kp = obs._missing(kp, (z < 0.3)[None])
    T = kp.shape[1]
    if scenario == "heavy_noise":
        kp = obs.add_pixel_noise(kp, 8.0, g)
        kp = obs.swap_left_right(kp, fmt, 0.05, g)
        kp = obs.add_outliers(kp, 0.02, g)
    else:
        kp = obs.add_pixel_noise(kp, 2.0, g)
    if scenario == "legs_hidden":
        legs = obs.keypoint_group(fmt, "legs")
        kp = obs.hide_span(kp, legs, int(0.3 * T), int(0.7 * T) - int(0.3 * T))
    elif scenario == "missing_frames":
        kp = obs.drop_joints(obs.drop_frames(kp, 0.1, g, burst=5.0), 0.1, g)
    elif scenario not in ("clean", "heavy_noise"):
        raise ValueError(f"bench.py: unknown scenario {scenario!r}")
    kp = obs.truncate_to_image(kp, clip.cam.width, clip.cam.height)
    # a limb joint counts as hidden in a frame when none of its keypoints was seen
    vis = kp[0, ..., 2] > 0
    hidden = torch.stack([~vis[:, ids].any(-1) for ids in _limb_keypoint_ids(fmt.name)], -1)
    return Case(clip, scenario, Keypoints(kp, fmt.name, clip.fps, clip.cam.width, clip.cam.height, clip.name), hidden)


# ------------------------------------------------------------------------------------------- metrics

def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def evaluate_case(method: Method, case: Case) -> dict:
    """Run ``method`` on one case and score it against the ground truth. Returns a flat dict of
    metrics (mm, m/s, seconds per second of motion; NaN where a metric does not apply)."""
    t0, c0 = time.perf_counter(), time.process_time()
    motion = method(case.kp, case.clip.cam)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    joints = motion[0].fk()[0][0].detach().double()                          # (T, 22, 3) world
    T = case.kp.frames
    finite = torch.isfinite(joints).all(-1).all(-1)
    gt_limbs, gt_feet = case.clip.limbs.double()[finite], case.clip.feet.double()[finite]
    pred = joints[finite]
    hidden = case.hidden[finite].numpy()
    ok = int(finite.sum())
    res = {"clip": case.clip.name, "scenario": case.scenario, "frames": T, "failed_frames": T - ok,
           "sec_per_sec": wall / (T / case.clip.fps), "cpu_sec_per_sec": cpu / (T / case.clip.fps),
           "wall_s": wall, "peak_rss_mb": _rss_mb()}
    if ok < 3:
        return {**res, **{k: float("nan") for k in ("pa_mpjpe", "hidden_mpjpe", "wa_mpjpe", "accel",
                                                     "foot_skating", "penetration")}}
    feet = pred[:, CONTACT_JOINTS]
    gt_contacts = foot_contacts(gt_feet[None], case.clip.fps)[0].numpy() > 0.5
    return {**res,
            "pa_mpjpe": metrics.pa_mpjpe(pred[:, LIMB_IDS], gt_limbs),
            "hidden_mpjpe": metrics.mpjpe_on(pred[:, LIMB_IDS], gt_limbs, hidden),
            "wa_mpjpe": metrics.wa_mpjpe(pred[:, LIMB_IDS], gt_limbs),
            "accel": metrics.accel_error(pred[:, LIMB_IDS], gt_limbs),
            "foot_skating": metrics.foot_skating(feet, case.clip.fps, gt_contacts),
            "penetration": metrics.ground_penetration(feet, foot_clearance(motion.scales[:1].double())[0])}


# ------------------------------------------------------------------------------------------- methods

def fit_method(iterations: tuple[int, int] | None = None) -> Method:
    from .fit import FitConfig, fit
    cfg = FitConfig() if iterations is None else FitConfig(iterations=iterations)
    return lambda kp, cam: fit(kp, cam, cfg, generator=torch.Generator().manual_seed(0))


def seeing_pitch(method: Method, pitch: str) -> Method:
    """``method`` given the camera's pitch ("given"), a level camera ("level") or the pitch found from the
    2D, else level ("auto": ``camera_pitch.with_estimated_pitch``, as ``seqprior-infer --pitch auto``)."""
    if pitch == "given":
        return method
    from .camera_pitch import with_estimated_pitch

    def run(kp, cam: Camera):
        return method(kp, with_estimated_pitch(kp, cam)[0] if pitch == "auto" else replace(cam, pitch=0.0))
    return run


def prior_methods(checkpoint: str | None, steps_list: list[int]) -> dict[str, Method]:
    """``prior@N`` for each step count (the default first), or {} without a prior or checkpoint."""
    try:
        from .prior import DEFAULT_CHECKPOINT, Prior
    except ImportError as e:
        print(f"bench: prior not importable ({e}); fit only", file=sys.stderr)
        return {}
    path = Path(checkpoint) if checkpoint else DEFAULT_CHECKPOINT
    if not path.is_file():
        print(f"bench: no checkpoint at {path}; fit only", file=sys.stderr)
        return {}
    from .reconstruct import ReconstructConfig
    prior = Prior.load(path)
    default = ReconstructConfig().steps
    steps = [default] + [s for s in steps_list if s != default]
    return {f"prior@{s}": (lambda kp, cam, s=s: prior.reconstruct(kp, cam, steps=s, seed=0)) for s in steps}


# ------------------------------------------------------------------------------------------- reports

COLUMNS = (("pa_mpjpe", "PA-MPJPE mm"), ("hidden_mpjpe", "hidden mm"), ("wa_mpjpe", "WA-MPJPE mm"),
           ("accel", "accel mm/f2"), ("foot_skating", "skate m/s"), ("penetration", "penetr. mm"),
           ("failed_frames", "failed fr"), ("sec_per_sec", "s per s"), ("cpu_sec_per_sec", "CPU s per s"),
           ("peak_rss_mb", "peak RSS MB"))


SPLITS = ("held-out", "trained-on", "synthetic")


def clip_split(name: str, holdout: set[str]) -> str:
    """Which part of the data a clip is to the prior: its training data, held out, or synthetic."""
    return "synthetic" if name.startswith("synthetic") else "held-out" if name in holdout else "trained-on"


def checkpoint_holdout(checkpoint: str | None) -> set[str]:
    """The BVH clips the checkpoint's training held out (its config says), or none."""
    from .checkpoint import CheckpointError, load_checkpoint
    from .prior import DEFAULT_CHECKPOINT
    try:
        return set(load_checkpoint(checkpoint or DEFAULT_CHECKPOINT)["config"]["data"].get("holdout", ()))
    except (CheckpointError, KeyError):
        return set()


def summarize(rows: list[dict]) -> list[dict]:
    """Mean of every metric per (split, scenario, method), NaNs ignored; failed frames summed."""
    out = []
    keys = {(r["split"], r["scenario"], r["method"]) for r in rows}
    for key in sorted(keys, key=lambda k: (SPLITS.index(k[0]), SCENARIOS.index(k[1]), k[2])):
        group = [r for r in rows if (r["split"], r["scenario"], r["method"]) == key]
        agg = {"split": key[0], "scenario": key[1], "method": key[2], "cases": len(group)}
        for col, _ in COLUMNS:
            vals = np.array([r[col] for r in group], dtype=np.float64)
            agg[col] = float(vals.sum()) if col == "failed_frames" else \
                (float(np.nanmean(vals)) if np.isfinite(vals).any() else float("nan"))
        out.append(agg)
    return out


def markdown_table(summary: list[dict]) -> str:
    head = "| clips | scenario | method | cases | " + " | ".join(t for _, t in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (4 + len(COLUMNS))]
    for s in summary:
        cells = [f"{s[c]:.0f}" if c in ("failed_frames", "peak_rss_mb") else f"{s[c]:.3g}" for c, _ in COLUMNS]
        lines.append(f"| {s['split']} | {s['scenario']} | {s['method']} | {s['cases']} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def scaling_run(methods: dict[str, Method], clip: Clip, lengths: list[float], seed: int) -> list[dict]:
    """Time per method on the clip looped to each length (seconds), clean scenario."""
    out = []
    for seconds in lengths:
        n = int(round(seconds * clip.fps))
        reps = -(-n // clip.markers.shape[0])
        loop = lambda x: x.repeat(reps, 1, 1)[:n]  # noqa: E731
        long = Clip(f"{clip.name}_loop{seconds:g}s", loop(clip.markers), loop(clip.limbs), loop(clip.feet),
                    clip.cam, clip.ground_y, clip.fps, clip.keypoint_format)
        case = make_case(long, "clean", seed)
        for name, m in methods.items():
            t0, c0 = time.perf_counter(), time.process_time()
            m(case.kp, case.clip.cam)
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            print(f"  scaling {name:>10} {seconds:6.0f} s clip: {wall:7.1f} s wall, {cpu:7.1f} s CPU", flush=True)
            out.append({"method": name, "seconds": seconds, "wall_s": wall, "cpu_s": cpu, "peak_rss_mb": _rss_mb()})
    return out


def write_plots(out: Path, summary: list[dict], scaling: list[dict]) -> None:
    """Error vs prior steps (fit as a flat line) and time vs clip length."""
    from .plots import save_plot
    steps = sorted({int(s["method"].split("@")[1]) for s in summary if s["method"].startswith("prior@")})
    curves = {}
    split = next((sp for sp in SPLITS if any(s["split"] == sp for s in summary)), None)
    for sc in sorted({s["scenario"] for s in summary}, key=SCENARIOS.index):
        by = {s["method"]: s["pa_mpjpe"] for s in summary if s["scenario"] == sc and s["split"] == split}
        if steps:
            curves[f"prior {sc}"] = (steps, [by[f"prior@{k}"] for k in steps])
        if "fit" in by:
            xs = steps or [0, 1]
            curves[f"fit {sc}"] = (xs, [by["fit"]] * len(xs))
    save_plot(out / "plot_steps.png", curves, f"PA-MPJPE vs sampling steps ({split} clips)", "steps", "PA-MPJPE (mm)")
    if scaling:
        lines = {}
        for r in scaling:
            lines.setdefault(r["method"], ([], []))
            lines[r["method"]][0].append(r["seconds"])
            lines[r["method"]][1].append(r["wall_s"])
        save_plot(out / "plot_scaling.png", lines, "time vs clip length", "clip length (s)", "wall time (s)")


# ------------------------------------------------------------------------------------------- main

def build_clips(args, gen: torch.Generator) -> list[Clip]:
    heights, on_joints = tuple(args.camera_height), args.keypoints == "joints"
    clips = synthetic_clips(args.synthetic, args.max_seconds, args.seed, gen, args.fps, heights, on_joints,
                            args.format) \
        if args.synthetic else []
    files = sorted(Path(args.bvh).glob("*.bvh")) if Path(args.bvh).is_dir() else []
    if not files:
        print(f"bench: no .bvh files in {args.bvh}", file=sys.stderr)
    if args.clips:
        wanted = args.clips.split(",")
        chosen = [f for f in files if any(w in f.stem for w in wanted)]
        if files and not chosen:
            raise ValueError(f"--clips {args.clips!r} matches none of the {len(files)} clips in {args.bvh}")
        files = chosen
    for f in files[:2] if args.quick else files:
        print(f"bench: loading {f.name}", flush=True)
        try:
            clips.append(bvh_clip(f, args.max_seconds, gen, args.fps, heights, on_joints, args.format))
        except (BVHError, ValueError) as e:
            print(f"bench: skipping {f.name}: {e}", file=sys.stderr)
    return clips


def _synthetic_available() -> bool:
    try:
        from .synthetic import generate  # noqa: F401
        return True
    except ImportError:
        return False


def parse_args(argv: list[str] | None) -> argparse.Namespace:
    ap = argparse.ArgumentParser(prog="seqprior-bench", description="seqprior benchmark: prior vs fit")
    ap.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    ap.add_argument("--bvh", default=None, help="folder of BVH clips (default ../shared/data/cmu)")
    ap.add_argument("--clips", default="", help="comma-separated substrings of clip names to keep")
    ap.add_argument("--max-seconds", type=float, default=10.0, help="seconds per clip, from its middle")
    ap.add_argument("--fps", type=float, default=FPS, help="frame rate the clips are made at (default 30)")
    ap.add_argument("--synthetic", type=int, default=None, help="held-out synthetic clips (default 4, 0 in --quick)")
    ap.add_argument("--camera-height", type=float, nargs=2, default=CAMERA_HEIGHTS, metavar=("LO", "HI"),
                    help="camera height range in metres (default 1 1.6), aimed at the body's centre")
    ap.add_argument("--pitch", choices=("given", "level", "auto"), default="given",
                    help="the methods get the camera's pitch, a level camera, or the pitch estimated from the 2D")
    ap.add_argument("--keypoints", choices=("markers", "joints"), default="markers",
                    help="where the 2D keypoints sit on the body: our detector-like markers (hips above and "
                         "outside the hip joints), or the hips, neck, heels and toes on their joints")
    ap.add_argument("--format", choices=FORMATS, default=FORMAT,
                    help=f"the 2D keypoints' format (default {FORMAT}); the keypoints a format lacks are not given")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS), help=f"comma-separated, of {', '.join(SCENARIOS)}")
    ap.add_argument("--methods", default="prior,fit", help="which of prior, fit to run")
    ap.add_argument("--steps-list", default="10,50", help="extra prior step counts")
    ap.add_argument("--checkpoint", default=None, help="prior checkpoint (default: the shipped one)")
    ap.add_argument("--scaling", default="10,40,160", help="clip lengths (s) of the scaling run; '' to skip")
    ap.add_argument("--out", default="bench_out")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    ap.add_argument("--quick", action="store_true", help="smoke test: 2 clips, clean only, no scaling")
    args = ap.parse_args(argv)
    if args.bvh is not None and not Path(args.bvh).is_dir():
        ap.error(f"--bvh {args.bvh}: not a folder")
    args.bvh = args.bvh or str(DEFAULT_BVH)
    if args.checkpoint is not None and not Path(args.checkpoint).is_file():
        ap.error(f"--checkpoint {args.checkpoint}: no such file")
    for flag, given, known in (("--scenarios", args.scenarios, SCENARIOS), ("--methods", args.methods, METHODS)):
        unknown = [s for s in given.split(",") if s and s not in known]
        if unknown:
            ap.error(f"{flag}: unknown {', '.join(unknown)} (known: {', '.join(known)})")
    if not args.max_seconds > 0:
        ap.error(f"--max-seconds must be positive, got {args.max_seconds}")
    if args.threads is not None and args.threads < 1:
        ap.error(f"--threads must be at least 1, got {args.threads}")
    try:                                       # fail now, not after a run of half an hour (a file: not a folder)
        check_writable(args.out)
    except OSError as e:
        ap.error(f"--out {args.out}: cannot write results there ({e.strerror or e})")
    if not args.fps > 0:
        ap.error(f"--fps must be positive, got {args.fps}")
    if not 0 < args.camera_height[0] <= args.camera_height[1]:
        ap.error(f"--camera-height needs 0 < LO <= HI, got {args.camera_height}")
    if not all(s.strip().isdigit() and int(s) >= 1 for s in args.steps_list.split(",") if s):
        ap.error(f"--steps-list needs step counts of at least 1, got {args.steps_list!r}")
    if args.quick:
        args.scenarios, args.scaling, args.steps_list = "clean", "", ""
        args.synthetic = 0 if args.synthetic is None else args.synthetic
    if args.synthetic is None:
        args.synthetic = 4
    if args.synthetic and not _synthetic_available():
        print("bench: seqprior.synthetic not available; BVH clips only", file=sys.stderr)
        args.synthetic = 0
    return args


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    gen = torch.Generator().manual_seed(args.seed)
    wanted = args.methods.split(",")
    methods: dict[str, Method] = {}
    if "prior" in wanted:
        methods.update(prior_methods(args.checkpoint, [int(s) for s in args.steps_list.split(",") if s]))
    if "fit" in wanted:
        methods["fit"] = fit_method()
    methods = {name: seeing_pitch(m, args.pitch) for name, m in methods.items()}
    try:
        clips = build_clips(args, gen)
    except ValueError as e:
        print(f"seqprior-bench: error: {e}", file=sys.stderr)
        return 2
    if not clips or not methods:
        print(f"seqprior-bench: error: nothing to run: no {'clips (see above)' if not clips else 'methods'}",
              file=sys.stderr)
        return 2
    scenarios = [s for s in args.scenarios.split(",") if s]
    holdout = checkpoint_holdout(args.checkpoint)   # split by what the prior trained on, for every method
    rows = []
    for ci, clip in enumerate(clips):
        for si, sc in enumerate(scenarios):
            case = make_case(clip, sc, args.seed * 1000 + ci * 10 + si)
            for name, m in methods.items():
                r = {"method": name, "split": clip_split(clip.name, holdout), **evaluate_case(m, case)}
                rows.append(r)
                print(f"[{ci + 1}/{len(clips)}] {clip.name:>16} {sc:>14} {name:>9}: PA {r['pa_mpjpe']:6.1f} mm  "
                      f"hidden {r['hidden_mpjpe']:6.1f}  WA {r['wa_mpjpe']:6.1f}  {r['sec_per_sec']:5.2f} s/s "
                      f"({r['cpu_sec_per_sec']:.2f} CPU s/s)", flush=True)
    lengths = [float(s) for s in args.scaling.split(",") if s]
    scaling = scaling_run(methods, clips[-1], lengths, args.seed) if lengths else []
    summary = summarize(rows)
    table = markdown_table(summary)
    print(table)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps({"summary": summary, "cases": rows, "scaling": scaling,
                                                  "args": vars(args)}, indent=1, default=float))
    scal = "\n".join(f"| {r['method']} | {r['seconds']:g} | {r['wall_s']:.1f} | {r['cpu_s']:.1f} |" for r in scaling)
    (out / "results.md").write_text(f"# seqprior benchmark\n\n{table}\n\n" + (
        f"## Scaling\n\n| method | clip s | wall s | CPU s |\n|---|---|---|---|\n{scal}\n" if scaling else ""))
    write_plots(out, summary, scaling)
    print(f"wrote {out}/results.json, results.md, plots")
    return 0


if __name__ == "__main__":
    sys.exit(main())
