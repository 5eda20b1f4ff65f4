"""Camera: projection and rays are inverse, the gravity-view conventions, the default field of view."""
import math

import pytest
import torch

from seqprior.camera import Camera


def test_level_camera_conventions():
    cam = Camera.from_image(1920, 1080, focal=1000)
    uv, z = cam.project(torch.tensor([[0.0, 0.0, 5.0], [0.0, 1.0, 5.0], [1.0, 0.0, 5.0]]))
    assert torch.allclose(uv[0], torch.tensor([960.0, 540.0]))
    assert uv[1, 1] < 540                     # up in the world is up in the image (smaller v)
    assert uv[2, 0] < 960                     # +X (a person's left when facing the camera) is image left
    assert torch.allclose(z, torch.full((3,), 5.0))


def test_rays_invert_projection_with_pitch_and_roll():
    cam = Camera.from_image(1280, 720, focal=900, pitch=math.radians(-20), roll=math.radians(3))
    X = torch.randn(100, 3, dtype=torch.float64) + torch.tensor([0, -1.0, 6.0], dtype=torch.float64)
    uv, _ = cam.project(X)
    r = cam.rays(uv)
    assert torch.allclose(r, torch.nn.functional.normalize(X, dim=-1), atol=1e-9)


def test_pitch_down_sees_the_floor_in_the_centre():
    cam = Camera.from_image(640, 480, pitch=math.radians(-30))
    ray = cam.rays(torch.tensor([[320.0, 240.0]]))[0]
    assert ray[1] < -0.49 and ray[2] > 0.8    # the optical axis points down and forward


def test_default_focal_and_errors():
    cam = Camera.from_image(1920, 1080)
    assert cam.focal == pytest.approx(math.hypot(1920, 1080))
    with pytest.raises(ValueError):
        Camera.from_image(0, 100)
    with pytest.raises(ValueError):
        Camera.from_image(100, 100, focal=-1)
    for focal in (math.inf, math.nan):
        with pytest.raises(ValueError, match="focal must be a positive number"):
            Camera.from_image(100, 100, focal=focal)
