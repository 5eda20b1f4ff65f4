"""What ``seqprior-infer`` does, as library functions: camera from flags and camera.json, the two
methods, and the outputs (USD, npz or json joint positions, preview pictures)."""
from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from .camera import Camera
from .files import atomic_write, check_writable
from .keypoints import Keypoints, read_camera_json
from .motion import Motion
from .skeleton import PARENTS

OUTPUT_SUFFIXES = (".usda", ".usd", ".usdc", ".npz", ".json", ".bvh")
PREVIEW_SUFFIXES = (".png", ".gif", ".mp4")


PITCH_HINT_DEG = 5.0     # a level camera assumed where the feet show at least this pitch: say so


class InputError(ValueError):
    """Bad input or options; str is one line naming the file and the problem."""


def parse_pitch(text: str) -> float | str:
    """A --pitch value: "auto" or degrees in (-90, 90)."""
    try:
        value = text if text == "auto" else float(text)
    except ValueError:
        value = None
    if value is None or (value != "auto" and not -90 < value < 90):
        raise InputError(f"--pitch must be 'auto' or degrees between -90 and 90, got {text!r}")
    return value


OUTSIDE_MARGIN = 0.1     # keypoints this far (of the image's size) past its edges count as outside it
OUTSIDE_SHARE = 0.05     # more than this share of the keypoints outside: the image size is likely wrong


def outside_image_note(kp: Keypoints, width: int, height: int) -> str:
    """"" or a warning that many visible keypoints lie outside the image (a wrong or swapped size moves
    the principal point and the rays with it)."""
    pts = kp.data[kp.data[..., 2] > 0][:, :2]                                  # (N, 2) pixels
    size = torch.tensor([float(width), float(height)])
    if len(pts) == 0:
        return ""
    share = float(((pts < -OUTSIDE_MARGIN * size) | (pts > (1 + OUTSIDE_MARGIN) * size)).any(-1).float().mean())
    if share <= OUTSIDE_SHARE:
        return ""
    return (f"; warning: {100 * share:.0f} % of the keypoints lie outside the {width}x{height} image: is the "
            "image size right?")


def camera_frame(motion: Motion) -> Motion:
    """A world-frame result (ground at y = 0) back in its camera's gravity-view frame (camera at 0)."""
    lift = motion.root_pos.new_tensor([0.0, motion.camera_height or 0.0, 0.0])
    return replace(motion, root_pos=motion.root_pos - lift, camera_height=None)


def swap_note(motion: Motion, kp: Keypoints, camera: Camera) -> str:
    """"" or how many frames' 2D the reconstruction explains with left and right traded (the rule of
    ``fit.swapped_back`` as the refinement runs it, on the result): the detector's swaps that the
    refinement read through, said so that a user knows the 2D has them."""
    from .fit import marker_format, residual_scale_px, swapped_back
    from .reconstruct import ReconstructConfig, refine_fit_config
    cfg = refine_fit_config(ReconstructConfig())
    if cfg.swap_ratio <= 0:
        return ""
    fmt = marker_format(kp.format, cfg)
    data = kp.data.float()
    sigma = residual_scale_px(data, fmt, camera, cfg)
    traded = swapped_back(data, fmt, camera, camera_frame(motion), sigma, cfg.swap_ratio)
    n = int((traded != data).any(-1).any(-1).sum())
    return f"; {n} frame(s) of the 2D read with left and right swapped" if n else ""


def check_image_size(image_size) -> tuple[int, int] | None:
    """An --image-size (W, H) given, or None; InputError if it is not positive (0 would read as unknown)."""
    if image_size is not None and min(image_size) <= 0:
        raise InputError(f"--image-size must be positive, got {image_size[0]} {image_size[1]}")
    return None if image_size is None else (int(image_size[0]), int(image_size[1]))


def resolve_camera(input_path: Path, kp: Keypoints, image_size=None, focal=None,
                   pitch: float | str | None = None) -> tuple[Camera, str]:
    """Flags override camera.json (inside an INPUT folder), which overrides sizes stored in the input.
    ``pitch`` in degrees, "auto" (``camera_pitch.estimate_pitch``, level where the 2D does not tell it),
    or None: camera.json's "pitch" if it has one, else level (the contract's default; a pitch the feet
    show clearly is then only named in the note). Returns the camera and a note on its pitch (and on
    keypoints outside the image)."""
    check_image_size(image_size)
    cam = read_camera_json(input_path) if input_path.is_dir() else None
    cam = cam or {}
    width, height = image_size or (cam.get("width") or kp.width, cam.get("height") or kp.height)
    if not width or not height:
        raise InputError(f"{input_path}: image size unknown: pass --image-size W H or add camera.json")
    f = focal if focal is not None else cam.get("focal")
    given = cam.get("pitch") if pitch is None else pitch
    fixed = given not in (None, "auto")
    camera = Camera.from_image(int(width), int(height), f, pitch=math.radians(given) if fixed else 0.0)
    camera, note = _pitched(kp, camera, given)
    return camera, note + outside_image_note(kp, camera.width, camera.height)


def _pitched(kp: Keypoints, camera: Camera, given: float | str | None) -> tuple[Camera, str]:
    """The camera with the pitch ``given`` (degrees, "auto" or None: see ``resolve_camera``) and a note."""
    from .camera_pitch import with_estimated_pitch
    if given not in (None, "auto"):
        return camera, f"pitch {float(given):.1f} deg"
    auto, est = with_estimated_pitch(kp, camera)
    if given == "auto":
        if est is None:
            return auto, "level camera (the feet do not show its pitch)"
        return auto, f"pitch {math.degrees(est.pitch):.1f} deg estimated from the feet"
    if est is not None and abs(est.pitch) >= math.radians(PITCH_HINT_DEG):
        return camera, f"level camera (the feet suggest {math.degrees(est.pitch):.1f} deg: --pitch auto takes it)"
    return camera, "level camera"


def check_output(path: Path, suffixes: tuple[str, ...] = OUTPUT_SUFFIXES, what: str = "output") -> None:
    """Before any work: the output's kind and folder, so a bad name fails fast and writes nothing."""
    if path.suffix.lower() not in suffixes:
        raise InputError(f"{path}: {what} must end in one of {', '.join(suffixes)}")
    if not path.parent.is_dir():
        raise InputError(f"{path}: output folder {path.parent} does not exist")
    if path.is_dir():
        raise InputError(f"{path}: output is a folder, not a file")
    try:                                   # a folder we cannot write to fails now, not after the work
        check_writable(path.parent)
    except OSError as e:
        raise InputError(f"{path}: cannot write in {path.parent} ({e.strerror or e})") from None


def step_count(method: str, steps: int | None) -> int:
    """The sampler and optimiser steps ``run_method`` takes at the default configs (a progress total)."""
    if method == "fit":
        from .fit import FitConfig
        fc = FitConfig()
        return sum(fc.iterations) + fc.coarse_iterations
    from .reconstruct import ReconstructConfig
    rc = ReconstructConfig()
    return (rc.steps if steps is None else steps) + rc.refine_root_iters + rc.refine_coarse_iters + rc.refine_iters


def run_method(method: str, kp: Keypoints, camera: Camera, steps: int | None, seed: int,
               checkpoint: str | None, device: str) -> Motion:
    """Reconstruct every track of ``kp`` with ``method`` ('prior' or 'fit'). World frame, ground y = 0.
    Shows a progress line on stderr over its sampler and optimiser steps."""
    from .progress import Progress, reporting
    if method == "fit":
        from .fit import fit
        with Progress(step_count(method, steps), "fit") as bar, reporting(bar):
            return fit(kp, camera, generator=torch.Generator().manual_seed(seed))
    from .prior import Prior
    prior = Prior.load(checkpoint, device=device)
    with Progress(step_count(method, steps), "prior") as bar, reporting(bar):
        return prior.reconstruct(kp, camera, steps=steps, seed=seed)


def write_output(path: Path, motion: Motion, camera: Camera, present: torch.Tensor | None = None) -> list[Path]:
    """.usd(a|c): the USD contract (a person invisible where ``present`` (P, T) is False); .npz: joints
    (P, T, 22, 3), names, fps, present (P, T); .json: the same as lists; .bvh: one file per person
    (``bvh_export``). Returns the files written."""
    from .skeleton import JOINT_NAMES
    suffix = path.suffix.lower()
    present = torch.ones(motion.batch, motion.frames, dtype=torch.bool) if present is None else present.bool()
    if suffix in (".usda", ".usd", ".usdc"):
        motion.save_usd(path, camera=camera, present=present.cpu().numpy())
        return [path]
    if suffix == ".bvh":
        return motion.save_bvh(path)
    joints = motion.fk()[0].detach().cpu().numpy().astype(np.float32)
    if suffix == ".npz":
        atomic_write(path, lambda p: np.savez_compressed(p, joints=joints, names=np.array(JOINT_NAMES),
                                                         fps=motion.fps, present=present.cpu().numpy()))
    else:
        doc = {"fps": motion.fps, "names": list(JOINT_NAMES), "joints": joints.round(5).tolist(),
               "present": present.cpu().tolist()}
        atomic_write(path, lambda p: p.write_text(json.dumps(doc)))
    return [path]


def write_preview(path: Path, motion: Motion, kp: Keypoints, camera: Camera) -> None:
    """The reconstructed skeletons projected over the input keypoints (.png sheet, .gif, .mp4)."""
    from .render import iter_overlay_frames, sheet_times, write_animation
    pos = camera_frame(motion).fk()[0].detach()                               # (P, T, J, 3) camera's frame
    uv, _ = camera.project(pos)                                                # (P, T, J, 2)
    uv = uv.masked_fill(~kp.present()[..., None, None], float("nan"))         # outside its track: not drawn
    T, J = uv.shape[1:3]
    # all persons in one picture: stack them as one skeleton of P * J joints
    parents = [p + J * i if p >= 0 else -1 for i in range(motion.batch) for p in PARENTS]
    joints_uv = uv.permute(1, 0, 2, 3).reshape(T, -1, 2)
    kp2d = kp.data.permute(1, 0, 2, 3).reshape(T, -1, 3)
    times = sheet_times(T) if path.suffix.lower() == ".png" else None         # a sheet renders only its frames
    frames = iter_overlay_frames(joints_uv, kp2d, camera.width, camera.height, parents, times=times)
    atomic_write(path, lambda tmp: write_animation(tmp, frames, fps=motion.fps))
