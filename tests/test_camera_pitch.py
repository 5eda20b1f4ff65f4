"""Camera pitch from the 2D: recovered where the feet cross a floor in depth, refused where they do not,
and how camera.json / --pitch choose it (level by default)."""
import json
import math
from dataclasses import replace

import pytest
import torch

from seqprior.camera import Camera
from seqprior.camera_pitch import estimate_pitch, robust_line
from seqprior.inference import InputError, parse_pitch, resolve_camera
from seqprior.keypoint_formats import load_format
from seqprior.keypoints import KeypointError, Keypoints, write_openpose_folder
from seqprior.motion import Motion
from seqprior.observations import CameraBatch, project_markers
from seqprior.skeleton import NUM_JOINTS


def _glide(x: torch.Tensor, z: torch.Tensor, lift: torch.Tensor | None = None) -> Motion:
    """A standing body whose pelvis moves along (x, z) with its feet on one floor 1.5 m below the camera
    (raised by ``lift`` (T,) metres where given), facing the camera. Gravity-view frame."""
    T = len(x)
    y = torch.full((T,), -1.5 + 0.93) + (0 if lift is None else lift)
    root = torch.stack([x, y, z], -1)[None]                                    # (1, T, 3)
    rot = torch.eye(3).expand(1, T, NUM_JOINTS, 3, 3).clone()
    return Motion(root, rot, torch.zeros(1, T, 4), torch.ones(1, 4), 30.0)


def _seen(motion: Motion, cam: Camera, noise: float = 1.0) -> Keypoints:
    kp = project_markers(motion, CameraBatch.from_cameras([cam]), load_format("body25")).float()
    g = torch.Generator().manual_seed(0)
    kp[..., :2] += noise * torch.randn(kp[..., :2].shape, generator=g)
    return Keypoints(kp, "body25", 30.0, cam.width, cam.height, "test")


T = 90
TOWARDS = (0.4 * torch.sin(torch.linspace(0, 3, T)), torch.linspace(8.0, 4.0, T))   # walks 4 m towards it


@pytest.mark.parametrize("degrees", [-14.0, 0.0, 6.0])
def test_pitch_is_recovered_from_feet_that_cross_a_floor_in_depth(degrees):
    cam = Camera.from_image(1920, 1080, 1500.0, pitch=math.radians(degrees))
    kp = _seen(_glide(*TOWARDS), cam)
    est = estimate_pitch(kp, replace(cam, pitch=0.0))                      # starts from a level guess
    assert est is not None and abs(math.degrees(est.pitch) - degrees) < 1.0
    assert est.depth_span > 3.0 and est.on_line > 0.95


def test_no_pitch_without_travel_in_depth_or_without_one_floor():
    cam = Camera.from_image(1920, 1080, 1500.0, pitch=math.radians(-10.0))
    across = _glide(torch.linspace(-2.0, 2.0, T), torch.full((T,), 6.0))
    assert estimate_pitch(_seen(across, cam), replace(cam, pitch=0.0)) is None
    # climbing: the feet change level every 10 frames, so no one floor explains them
    steps = torch.tensor([0.0, 0.5, 0.2, 0.8, 0.1, 0.6, 0.3, 0.9, 0.4])[torch.arange(T) // 10]
    assert estimate_pitch(_seen(_glide(*TOWARDS, lift=steps), cam), replace(cam, pitch=0.0)) is None
    nobody = _seen(_glide(*TOWARDS), cam)
    nobody.data[..., 2] = 0
    assert estimate_pitch(nobody, cam) is None


def test_robust_line_ignores_outliers():
    z = torch.linspace(0, 4, 50, dtype=torch.float64)
    y = 0.3 - 0.1 * z
    y[::10] += 1.0                                                          # every 10th point far off
    a, b, se = robust_line(z, y, 0.05)
    assert abs(a - 0.3) < 1e-4 and abs(b + 0.1) < 1e-4 and se < 1e-3    # weights never reach 0


def test_camera_json_pitch_flags_and_auto(tmp_path):
    cam = Camera.from_image(1920, 1080, 1500.0, pitch=math.radians(-14.0))
    kp = _seen(_glide(*TOWARDS), cam)
    folder = tmp_path / "clip"
    write_openpose_folder(folder, kp, {"width": 1920, "height": 1080, "focal": 1500.0, "pitch": -12.0})
    given, note = resolve_camera(folder, kp)
    assert given.pitch == pytest.approx(math.radians(-12.0)) and note == "pitch -12.0 deg"
    flag, _ = resolve_camera(folder, kp, pitch=-3.0)                         # the flag overrides the file
    assert flag.pitch == pytest.approx(math.radians(-3.0))
    auto, note = resolve_camera(folder, kp, pitch="auto")
    assert abs(math.degrees(auto.pitch) + 14.0) < 1.0 and "estimated" in note
    (folder / "camera.json").write_text(json.dumps({"width": 1920, "height": 1080, "focal": 1500.0}))
    level, note = resolve_camera(folder, kp)                                 # no pitch anywhere: level,
    assert level.pitch == 0.0 and "-13" in note and "--pitch auto" in note   # what the feet show named
    across = _seen(_glide(torch.linspace(-2, 2, T), torch.full((T,), 6.0)), cam)
    level, note = resolve_camera(folder, across, pitch="auto")
    assert level.pitch == 0.0 and note.startswith("level")                  # nothing to estimate from
    assert resolve_camera(folder, _seen(_glide(*TOWARDS), replace(cam, pitch=0.0)))[1] == "level camera"
    (folder / "camera.json").write_text(json.dumps({"width": 1920, "height": 1080, "pitch": 95}))
    with pytest.raises(KeypointError, match="pitch"):
        resolve_camera(folder, kp)
    assert parse_pitch("auto") == "auto" and parse_pitch("-7.5") == -7.5
    for bad in ("down", "90", "nan"):
        with pytest.raises(InputError, match="--pitch"):
            parse_pitch(bad)


def test_bench_cameras_and_the_pitch_the_methods_see():
    from seqprior.bench import place_camera, seeing_pitch
    cam = Camera.from_image(1920, 1080, 1500.0, pitch=math.radians(-14.0))
    kp = _seen(_glide(*TOWARDS), cam)
    seen = {}
    for mode in ("given", "level", "auto"):
        seeing_pitch(lambda k, c, mode=mode: seen.__setitem__(mode, c.pitch), mode)(kp, cam)
    assert seen["given"] == cam.pitch and seen["level"] == 0.0 and abs(math.degrees(seen["auto"]) + 14.0) < 1.0
    body = _glide(*TOWARDS).fk()[0][0]                                       # (T, 22, 3) around y = -0.57
    body = body - torch.tensor([0.0, body[..., 1].min(), 0.0])                # feet on y = 0
    _, high, ground = place_camera(body, torch.Generator().manual_seed(0), heights=(2.5, 2.5))
    assert ground == -2.5 and high.pitch < math.radians(-10)                  # aimed down at the body


def test_cli_pitch_auto_and_its_note(tmp_path, tiny_checkpoint, capsys):
    from infer.cli import main
    cam = Camera.from_image(1920, 1080, 1500.0, pitch=math.radians(-14.0))
    folder = tmp_path / "walk"
    write_openpose_folder(folder, _seen(_glide(*TOWARDS), cam), {"width": 1920, "height": 1080, "focal": 1500.0})
    args = ["--checkpoint", str(tiny_checkpoint), "--steps", "2", "--device", "cpu"]
    assert main([str(folder), "-o", str(tmp_path / "a.npz"), "--pitch", "auto", *args]) == 0
    assert "deg estimated from the feet" in capsys.readouterr().out
    assert main([str(folder), "-o", str(tmp_path / "b.npz"), *args]) == 0
    assert "level camera (the feet suggest -13" in capsys.readouterr().out
