"""Build the README example inputs from CMU BVH clips: ``python -m seqprior.examples OUT_DIR [--bvh DIR]``.

Each example is a CMU clip resampled to 30 fps, placed before a static level camera (1920x1080,
focal 1500 px, 1.3 m above the ground, seeded random heading, moved back until the person stays in
view), with BODY_25 keypoints projected from the source skeleton's own joints
(``mocap_markers.source_keypoints``: the offsets of ``assets/keypoints/body25.json`` applied in the
source joints' frames), 2 px noise and
confidences 0.8-0.95, then corrupted per scenario. Written as OpenPose frame files + ``camera.json``,
plus ``ground_truth.npz``: the 12 limb joints of the source in the camera's gravity-view frame.
"""
from __future__ import annotations

import argparse
import json
import math
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .bvh import bvh_forward_kinematics, read_bvh
from .camera import Camera
from .keypoint_formats import CANONICAL
from .keypoints import Keypoints, write_openpose_folder
from .mocap_markers import LIMB_JOINTS, source_joints, source_keypoints, source_limb_joints
from .rotations import axis_rotation

FPS = 30.0
IMAGE = dict(width=1920, height=1080, focal=1500)
CAMERA_HEIGHT = 1.3
LEG_KEYPOINTS = ("MidHip", "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle",
                 "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel")

@dataclass(frozen=True)
class ExampleSpec:
    name: str
    bvh: str               # file name inside the BVH folder
    start: float           # seconds into the clip
    seconds: float
    scenario: str          # clean | legs_hidden | missing_frames
    seed: int


EXAMPLES = (
    ExampleSpec("walk_clean", "08_04.bvh", 0.0, 4.0, "clean", 1),
    ExampleSpec("walk_legs_hidden", "05_01.bvh", 0.0, 4.9, "legs_hidden", 2),
    ExampleSpec("dance_missing_frames", "05_02.bvh", 1.0, 5.0, "missing_frames", 3),
)


def place_before_camera(points: Tensor, root: Tensor, heading: float, cam: Camera,
                        margin: float = 40.0) -> tuple[Tensor, Tensor]:
    """Turn the clip by ``heading`` about Y, centre its root path, put the ground at -CAMERA_HEIGHT and move
    it back from 4.5 m until every point projects inside the image. points (..., 3), root (F, 3) ->
    (rotation (3, 3), translation (3,)) with world = R @ p + t."""
    R = axis_rotation("Y", torch.tensor(heading, dtype=points.dtype))
    centre = R @ torch.stack([root[:, 0].mean(), root.new_zeros(()), root[:, 2].mean()])
    moved = points @ R.T - centre
    for depth in np.arange(4.5, 15.0, 0.25):
        t = torch.tensor([0.0, -CAMERA_HEIGHT, depth], dtype=points.dtype) - centre
        uv, z = cam.project(points @ R.T + t)
        inside = (uv[..., 0] > margin) & (uv[..., 0] < cam.width - margin) & \
                 (uv[..., 1] > margin) & (uv[..., 1] < cam.height - margin) & (z > 1.5)
        if inside.all():
            return R, t
    raise ValueError(f"cannot fit the clip into the image (extent {moved.amax((0, 1)) - moved.amin((0, 1))})")


def corrupt(conf: Tensor, scenario: str, gen: torch.Generator) -> Tensor:
    """Zero confidences per scenario. conf (T, 25) -> (T, 25)."""
    T = conf.shape[0]
    conf = conf.clone()
    if scenario == "legs_hidden":  # legs behind something for the middle 40 %
        legs = [CANONICAL.index(n) for n in LEG_KEYPOINTS]
        conf[int(0.3 * T):int(0.7 * T), legs] = 0
    elif scenario == "missing_frames":  # about 10 % of frames without detection, in bursts of 2-6
        gone = torch.zeros(T, dtype=torch.bool)
        while gone.float().mean() < 0.1:
            n = int(torch.randint(2, 7, (), generator=gen))
            s = int(torch.randint(0, T - n, (), generator=gen))
            gone[s:s + n] = True
        conf[gone] = 0
    elif scenario != "clean":
        raise ValueError(f"unknown scenario {scenario!r}")
    return conf


def build_example(spec: ExampleSpec, bvh_dir: Path, out: Path) -> dict:
    """Write one example folder; returns a summary."""
    gen = torch.Generator().manual_seed(spec.seed)
    clip = read_bvh(bvh_dir / spec.bvh)
    pos, glob = bvh_forward_kinematics(clip)
    idx = (spec.start + torch.arange(int(round(spec.seconds * FPS))) / FPS) * clip.fps
    idx = idx.round().long().clamp(max=clip.frames - 1)        # 120 -> 30 fps: nearest source frames
    pos, glob = pos[idx], glob[idx]
    markers = source_keypoints(pos, clip.names, CANONICAL.name, glob)
    limbs = source_limb_joints(pos, clip.names)
    root = source_joints(pos, clip.names, ("pelvis",))[:, 0]                # (F, 3)
    cam = Camera.from_image(**IMAGE)
    heading = float(torch.rand((), generator=gen, dtype=torch.float64)) * 2 * math.pi
    R, t = place_before_camera(torch.cat([markers, limbs], 1), root, heading, cam)
    uv, _ = cam.project((markers @ R.T + t).float())
    uv = uv + 2.0 * torch.randn(uv.shape, generator=gen)
    conf = 0.8 + 0.15 * torch.rand(uv.shape[:-1], generator=gen)
    conf = corrupt(conf, spec.scenario, gen)
    data = torch.cat([uv * (conf > 0)[..., None], conf[..., None]], -1)
    folder = out / spec.name
    if folder.exists():
        shutil.rmtree(folder)
    write_openpose_folder(folder, Keypoints(data[None], "body25", FPS, cam.width, cam.height, spec.bvh), IMAGE)
    hidden = _hidden_limbs(conf)
    np.savez_compressed(folder / "ground_truth.npz", joints=(limbs @ R.T + t).float().numpy(),
                        names=np.array(LIMB_JOINTS), fps=np.float32(FPS), hidden=hidden.numpy(),
                        camera_height=np.float32(CAMERA_HEIGHT), source=np.array(spec.bvh))
    root_depth = (root @ R.T + t)[:, 2]
    return {"name": spec.name, "frames": int(data.shape[0]), "mean_depth_m": round(float(root_depth.mean()), 2),
            "heading_deg": round(math.degrees(heading), 1), "hidden_frames": int((conf == 0).all(-1).sum())}


def _hidden_limbs(conf: Tensor) -> Tensor:
    """(T, 25) keypoint confidences -> (T, 12) bool: the limb joint's own keypoint was not observed."""
    slot = {"hip": "Hip", "knee": "Knee", "ankle": "Ankle", "shoulder": "Shoulder", "elbow": "Elbow", "wrist": "Wrist"}
    idx = [CANONICAL.index(("L" if j.startswith("left") else "R") + slot[j.split("_")[1]]) for j in LIMB_JOINTS]
    return conf[:, idx] == 0


def main(argv: list[str] | None = None) -> int:
    default_bvh = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "cmu"
    ap = argparse.ArgumentParser(prog="python -m seqprior.examples", description=__doc__.splitlines()[0])
    ap.add_argument("out", type=Path, help="output folder, e.g. assets/examples")
    ap.add_argument("--bvh", type=Path, default=default_bvh, help="folder with the CMU .bvh clips")
    args = ap.parse_args(argv)
    for spec in EXAMPLES:
        if not (args.bvh / spec.bvh).is_file():
            print(f"error: {args.bvh / spec.bvh}: no such BVH file (pass --bvh DIR)", file=sys.stderr)
            return 2
        print(json.dumps(build_example(spec, args.bvh, args.out)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
