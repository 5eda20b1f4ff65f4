"""Cameras, projection, rays and the corruption primitives (seqprior.observations)."""
import math

import pytest
import torch

from seqprior.camera import Camera
from seqprior.keypoint_formats import FORMATS, canonical_mask, load_format, to_canonical
from seqprior.motion import Motion
from seqprior.observations import (CameraBatch, CameraConfig, CorruptionConfig, add_outliers, add_pixel_noise,
                                   base_confidence, corrupt, drop_frames, drop_joints, hide_span, keypoint_group,
                                   keypoints_to_rays, observe, project_markers, sample_cameras, set_confidences,
                                   swap_left_right, truncate_to_image)
from seqprior.rotations import axis_rotation, yaw_matrix


def walking_motion(B: int = 6, T: int = 32, seed: int = 0) -> Motion:
    """Stand-in motion in a ground frame: a T-pose body walking straight on, legs swinging."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(T) / 30.0
    heading = 2 * math.pi * torch.rand(B, generator=g)
    fwd = yaw_matrix(heading) @ torch.tensor([0.0, 0.0, 1.0])                    # (B, 3)
    start = torch.randn(B, 3, generator=g) * torch.tensor([2.0, 0.0, 2.0])
    root = start[:, None] + 1.2 * t[None, :, None] * fwd[:, None] + torch.tensor([0.0, 0.93, 0.0])
    rot = torch.eye(3).repeat(B, T, 22, 1, 1)
    rot[:, :, 0] = yaw_matrix(heading)[:, None]
    swing = 0.4 * torch.sin(2 * math.pi * 1.5 * t)
    rot[:, :, 1] = axis_rotation("X", swing)
    rot[:, :, 2] = axis_rotation("X", -swing)
    rot[:, :, 16] = axis_rotation("Z", torch.full((T,), -1.2))                 # arms down
    rot[:, :, 17] = axis_rotation("Z", torch.full((T,), 1.2))
    contacts = torch.zeros(B, T, 4)
    scales = 1 + 0.1 * torch.randn(B, 4, generator=g)
    return Motion(root, rot, contacts, scales, 30.0)


def clean_keypoints(B=4, T=40, K=25, seed=0):
    g = torch.Generator().manual_seed(seed)
    uv = torch.rand(B, T, K, 2, generator=g) * torch.tensor([1000.0, 800.0]) + 100
    return torch.cat([uv, torch.ones(B, T, K, 1)], -1)


def test_camera_batch_matches_camera():
    cam = Camera(1280, 720, 900.0, 650.0, 350.0, pitch=0.3, roll=-0.04)
    cb = CameraBatch.from_cameras([cam])
    assert torch.allclose(cb.R_c2w()[0], cam.R_c2w(), atol=1e-6)
    X = torch.randn(1, 5, 7, 3) + torch.tensor([0.0, 0.0, 5.0])
    uv, z = cb.project(X)
    uv_ref, z_ref = cam.project(X[0])
    assert torch.allclose(uv[0], uv_ref, atol=1e-3) and torch.allclose(z[0], z_ref, atol=1e-5)
    assert torch.allclose(cb.rays(uv)[0], cam.rays(uv_ref), atol=1e-5)
    back = cb.camera(0)
    assert (back.width, back.height) == (1280, 720) and math.isclose(back.pitch, 0.3, rel_tol=1e-6)


def test_gravity_view_keeps_shape_and_looks_at_person():
    m = walking_motion(B=64, T=32)
    g = torch.Generator().manual_seed(1)
    gv, cams = sample_cameras(m, CameraConfig(), g)
    p0, p1 = m.fk()[0], gv.fk()[0]
    d0, d1 = torch.cdist(p0.flatten(0, 1), p0.flatten(0, 1)), torch.cdist(p1.flatten(0, 1), p1.flatten(0, 1))
    assert torch.allclose(d0, d1, atol=1e-4)                       # rigid: joint distances unchanged
    # heights keep their order above the ground: y_gv = y_ground + ground_y
    assert torch.allclose(p1[..., 1], p0[..., 1] + cams.ground_y[:, None, None], atol=1e-4)
    assert ((-cams.ground_y >= 0.5) & (-cams.ground_y <= 2.5)).all()
    assert (gv.root_pos[..., 2] > 0).float().mean() > 0.95          # in front of the camera
    assert (cams.pitch.abs() <= math.radians(30) + 1e-6).all() and (cams.roll.abs() <= math.radians(3) + 1e-6).all()
    kp = project_markers(gv, cams, load_format("body25"))
    inside = truncate_to_image(kp, cams.width, cams.height)[..., 2].mean((1, 2))
    assert (inside > 0.5).float().mean() > 0.85                      # mostly in view ...
    assert (inside < 0.98).any()                                     # ... sometimes partly outside


def test_rays_reproject_to_keypoints():
    m = walking_motion(B=8, T=16)
    gv, cams = sample_cameras(m, CameraConfig(), torch.Generator().manual_seed(2))
    obs = observe(gv, cams, "body25", None, torch.Generator().manual_seed(3))
    vis = obs.vis > 0
    assert torch.allclose(obs.kp2d, obs.kp_clean)
    assert torch.allclose(obs.rays[vis].norm(dim=-1), torch.ones(int(vis.sum())), atol=1e-5)
    uv, depth = cams.project(obs.rays * 10.0)
    assert (depth[vis] > 0).all()
    assert (uv - obs.kp2d[..., :2])[vis].abs().max() < 0.05            # pixels
    rays, vis2 = keypoints_to_rays(obs.kp2d, cams)
    assert torch.equal(rays, obs.rays) and torch.equal(vis2, obs.vis)


@pytest.mark.parametrize("name", FORMATS)
def test_observe_canonical_slots(name):
    m = walking_motion(B=3, T=8)
    gv, cams = sample_cameras(m, CameraConfig(), torch.Generator().manual_seed(4))
    obs = observe(gv, cams, name, CorruptionConfig(), torch.Generator().manual_seed(5))
    assert obs.kp2d.shape == (3, 8, 25, 3) and obs.rays.shape == (3, 8, 25, 3) and obs.vis.shape == (3, 8, 25)
    absent = ~canonical_mask(load_format(name))
    assert (obs.kp2d[:, :, absent] == 0).all() and (obs.vis[:, :, absent] == 0).all()
    missing = obs.kp2d[..., 2] == 0
    assert (obs.kp2d[..., :2][missing] == 0).all() and (obs.rays[missing] == 0).all()
    assert ((obs.vis >= 0) & (obs.vis <= 1)).all()


@pytest.mark.parametrize("name", FORMATS)
def test_format_markers_equal_canonical_markers(name):
    """observe() works in canonical space; that is exact only if shared slots are the same markers."""
    fmt = load_format(name)
    m = walking_motion(B=2, T=4)
    gv, cams = sample_cameras(m, CameraConfig(), torch.Generator().manual_seed(7))
    own = to_canonical(project_markers(gv, cams, fmt), fmt)
    canon = project_markers(gv, cams, load_format("body25")) * canonical_mask(fmt)[:, None]
    assert torch.allclose(own, canon, atol=1e-4)


def test_observe_mixed_formats_per_sample():
    m = walking_motion(B=4, T=8)
    gv, cams = sample_cameras(m, CameraConfig(), torch.Generator().manual_seed(6))
    names = ["coco17", "body25", "coco17", "mediapipe33"]
    mixed = observe(gv, cams, names, None, torch.Generator())
    for i, name in enumerate(names):
        one = observe(gv[i], cams[i:i + 1], name, None, torch.Generator())
        assert torch.allclose(mixed.kp2d[i:i + 1], one.kp2d, atol=1e-4)
        assert torch.allclose(mixed.rays[i:i + 1], one.rays, atol=1e-6)
    with pytest.raises(ValueError):
        observe(gv, cams, names[:3], None, torch.Generator())


def test_pixel_noise_std():
    kp = clean_keypoints(B=2, T=200)
    kp[:, :, :3] = 0                                                # missing ones stay untouched
    out = add_pixel_noise(kp, torch.tensor([2.0, 6.0]), torch.Generator().manual_seed(0))
    d = out[..., :2] - kp[..., :2]
    assert (d[:, :, :3] == 0).all()
    assert abs(d[0, :, 3:].std() - 2.0) < 0.1 and abs(d[1, :, 3:].std() - 6.0) < 0.3


def test_confidences_torso_high_and_lower_when_noisy():
    fmt = load_format("body25")
    kp = clean_keypoints(B=2, T=100)
    g = torch.Generator().manual_seed(0)
    clean = set_confidences(kp, fmt, g, error_px=torch.zeros(2, 100, 25))[..., 2]
    noisy = set_confidences(kp, fmt, g, error_px=torch.full((2, 100, 25), 10.0))[..., 2]
    assert (clean.mean((0, 1)) > noisy.mean((0, 1))).all()
    neck, wrist = fmt.index("Neck"), fmt.index("RWrist")
    assert clean[..., neck].mean() > clean[..., wrist].mean() + 0.1
    assert (noisy >= 0.1).all() and (clean <= 1).all()
    assert base_confidence(fmt).shape == (25,)


def test_drop_joints_rate():
    out = drop_joints(clean_keypoints(B=4, T=100), 0.2, torch.Generator().manual_seed(0))
    missing = out[..., 2] == 0
    assert abs(missing.float().mean() - 0.2) < 0.02 and (out[missing] == 0).all()


def test_hide_span_hides_exactly_the_span():
    fmt = load_format("body25")
    legs = keypoint_group(fmt, "legs")
    assert {fmt.names[k] for k in legs} == {"RKnee", "RAnkle", "LKnee", "LAnkle", "LBigToe", "LSmallToe",
                                            "LHeel", "RBigToe", "RSmallToe", "RHeel"}
    kp = clean_keypoints(B=2, T=50)
    out = hide_span(kp, legs, start=torch.tensor([15, 0]), length=torch.tensor([20, 5]))
    hidden = out[..., 2] == 0
    expect = torch.zeros(2, 50, 25, dtype=torch.bool)
    expect[0, 15:35, legs] = True
    expect[1, 0:5, legs] = True
    assert torch.equal(hidden, expect)
    assert torch.equal(out[~hidden], kp[~hidden])


def test_drop_frames_rate_and_bursts():
    kp = clean_keypoints(B=64, T=100)
    out = drop_frames(kp, 0.1, torch.Generator().manual_seed(0), burst=5)
    frame_missing = (out[..., 2] == 0).all(-1)
    assert ((out[..., 2] == 0).any(-1) == frame_missing).all()     # whole frames only
    assert (frame_missing.sum(1) == 10).all()                        # exactly 10 % per sample
    runs = (frame_missing[:, 1:] & ~frame_missing[:, :-1]).sum() + frame_missing[:, 0].sum()
    assert frame_missing.sum() / runs > 2.0                          # in bursts, not single frames
    single = (drop_frames(kp, 0.1, torch.Generator().manual_seed(0), burst=1)[..., 2] == 0).all(-1)
    runs1 = (single[:, 1:] & ~single[:, :-1]).sum() + single[:, 0].sum()
    assert single.sum() / runs1 < 1.5


def test_swap_left_right_swaps():
    fmt = load_format("body25")
    kp = clean_keypoints(B=3, T=60)
    out = swap_left_right(kp, fmt, 0.1, torch.Generator().manual_seed(0), burst=3)
    changed = (out != kp).any(-1).any(-1)                            # (B, T)
    assert (changed.sum(1) == 6).all()
    flipped = kp[:, :, list(fmt.flip)]
    assert torch.equal(out[changed], flipped[changed]) and torch.equal(out[~changed], kp[~changed])
    legs = keypoint_group(fmt, "legs")
    out_legs = swap_left_right(kp, fmt, 0.5, torch.Generator().manual_seed(0), keypoints=legs)
    other = [k for k in range(25) if k not in legs]
    assert torch.equal(out_legs[:, :, other], kp[:, :, other]) and not torch.equal(out_legs, kp)
    with pytest.raises(ValueError):
        swap_left_right(kp, fmt, 0.1, torch.Generator(), keypoints=[fmt.index("RKnee")])


def test_outliers_far_with_moderate_confidence():
    kp = clean_keypoints(B=4, T=100)
    out = add_outliers(kp, 0.05, torch.Generator().manual_seed(0), distance=(0.3, 0.6), confidence=(0.3, 0.6))
    moved = (out[..., :2] - kp[..., :2]).norm(dim=-1)
    hit = moved > 0
    assert abs(hit.float().mean() - 0.05) < 0.01
    diag = (kp[..., :2].amax(2) - kp[..., :2].amin(2)).norm(dim=-1)    # (B, T)
    ratio = moved / diag[..., None]
    assert (ratio[hit] > 0.3 - 1e-4).all() and (ratio[hit] < 0.6 + 1e-4).all()
    assert ((out[..., 2][hit] >= 0.3) & (out[..., 2][hit] <= 0.6)).all()


def test_truncate_to_image():
    kp = torch.tensor([[[[10.0, 10.0, 0.9], [-1.0, 5.0, 0.9], [5.0, 481.0, 0.8], [639.0, 479.0, 0.7]]]])
    out = truncate_to_image(kp, 640, 480)
    assert torch.equal(out[..., 2], torch.tensor([[[0.9, 0.0, 0.0, 0.7]]]))
    assert (out[0, 0, 1] == 0).all()


def test_corrupt_mix_deterministic():
    fmt = load_format("coco17")
    m = walking_motion(B=32, T=32)
    gv, cams = sample_cameras(m, CameraConfig(), torch.Generator().manual_seed(0))
    clean = project_markers(gv, cams, fmt)
    size = (cams.width, cams.height)
    a, b, c = (corrupt(clean, fmt, size, CorruptionConfig(), torch.Generator().manual_seed(s)) for s in (7, 7, 8))
    assert torch.equal(a, b) and not torch.equal(a, c)
    missing = a[..., 2] == 0
    assert (a[..., :2][missing] == 0).all()
    lost = (missing & (clean[..., 2] > 0)).float().mean((1, 2))      # per-sample fraction lost
    assert lost.min() < 0.1 and lost.max() > 0.3                      # some nearly clean, some heavy
