"""Other frame rates: motions and keypoints resampled exactly where frames coincide, never across a gap;
the prior and the fit reconstruct at the rate they were built for and answer at the input's."""

import torch

from seqprior import Prior
from seqprior.fit import FitConfig, fit
from seqprior.keypoints import Keypoints, resample_keypoints
from seqprior.motion import Motion, resample_motion, resample_time, source_positions
from seqprior.rotations import axis_rotation, geodesic_angle

from test_fit import CAM, observe, walk
from test_prior import _keypoints


def _spin(T: int, fps: float) -> Motion:
    """float64: the root moving linearly, every joint turning at a constant rate about its own axis."""
    t = torch.arange(T, dtype=torch.float64) / fps
    axes = ("X", "Y", "Z")
    rot = torch.stack([axis_rotation(axes[j % 3], (0.5 + 0.1 * j) * t) for j in range(22)], 1)    # (T, 22, 3, 3)
    root = torch.stack([t, 0.9 + 0 * t, 4.0 - 2 * t], -1)
    return Motion(root[None], rot[None], torch.zeros(1, T, 4, dtype=torch.float64),
                  torch.ones(1, 4, dtype=torch.float64), fps)


def test_source_positions_cover_the_clip():
    assert source_positions(10, 60.0, 30.0).tolist() == [0, 2, 4, 6, 8, 9]   # the last: 10 clamped to 9
    assert source_positions(5, 30.0, 60.0).tolist() == [0, 0.5, 1, 1.5, 2, 2.5, 3, 3.5, 4]
    assert source_positions(1, 25.0, 30.0).tolist() == [0]
    assert source_positions(7, 30.0, 60.0, count=3).tolist() == [0, 0.5, 1]


def test_motion_resampling_round_trip_float64():
    m = _spin(11, 30.0)
    up = resample_motion(m, 60.0)
    assert up.frames == 21 and up.fps == 60.0 and up.rot.dtype == torch.float64
    back = resample_motion(up, 30.0, m.frames)
    assert torch.allclose(back.rot, m.rot, atol=1e-12) and torch.allclose(back.root_pos, m.root_pos, atol=1e-12)
    assert torch.allclose(up.root_pos, _spin(21, 60.0).root_pos, atol=1e-12)     # linear motion: exact between
    # between frames the rotations are proper and within 1e-3 rad of the constant-rate truth
    R = up.rot[0]
    assert torch.allclose(R @ R.transpose(-1, -2), torch.eye(3, dtype=R.dtype).expand_as(R), atol=1e-12)
    assert geodesic_angle(R, _spin(21, 60.0).rot[0]).max() < 1e-3


def test_resampled_rotations_keep_a_constant_turn_exactly_float64():
    # the spline runs through the rotations' logs relative to each frame: a constant turn stays constant
    up = resample_motion(_spin(11, 30.0), 60.0)
    assert torch.allclose(up.rot, _spin(21, 60.0).rot, atol=1e-9)


def test_cubic_upsampling_keeps_linear_motion_and_has_no_acceleration_spikes():
    t = torch.arange(11, dtype=torch.float64)
    x = torch.stack([torch.sin(0.3 * t), 2 * t - 1], -1)[None]                     # (1, 11, 2)
    pos = source_positions(11, 30.0, 60.0)
    cubic, linear = resample_time(x, pos, cubic=True), resample_time(x, pos)
    assert torch.allclose(cubic[0, :, 1], 2 * pos - 1, atol=1e-12)                 # to the last frame
    assert torch.equal(cubic[0, ::2], x[0])
    acc = lambda y: y[2:] - 2 * y[1:-1] + y[:-2]  # noqa: E731
    truth = acc(torch.sin(0.3 * pos))
    # linear interpolation bends at every input frame: second differences 0, a / 2, 0, ... for a / 4
    assert (acc(cubic[0, :, 0]) - truth).abs().mean() < 0.2 * (acc(linear[0, :, 0]) - truth).abs().mean()


def test_keypoint_resampling_refuses_rates_below_one_fps():
    """0.01 fps would turn 120 frames into 360 000 at 30: refused, not attempted."""
    import pytest
    kp = Keypoints(torch.zeros(1, 120, 25, 3), "body25", 0.01, 100, 100)
    with pytest.raises(ValueError, match="below 1 fps"):
        resample_keypoints(kp, 30.0)


def test_keypoint_resampling_interpolates_seen_and_never_bridges_a_gap():
    data = torch.zeros(1, 3, 2, 3)
    data[0, :, 0] = torch.tensor([[10.0, 20.0, 0.8], [12.0, 22.0, 0.6], [14.0, 24.0, 0.8]])
    data[0, :, 1] = torch.tensor([[5.0, 5.0, 0.9], [0.0, 0.0, 0.0], [9.0, 9.0, 0.9]])   # missing in frame 1
    kp = resample_keypoints(Keypoints(data, "coco17", 30.0, 100, 100), 60.0)
    assert kp.frames == 5 and kp.fps == 60.0 and kp.width == 100
    assert torch.allclose(kp.data[0, 1, 0], torch.tensor([11.0, 21.0, 0.7]))            # halfway, both seen
    assert torch.equal(kp.data[0, ::2], data[0])                                          # the input's frames kept
    c = kp.data[0, :, 1, 2]
    assert c[2] == 0                                            # the missing frame stays missing
    assert torch.equal(kp.data[0, 1, 1], data[0, 0, 1]) and torch.equal(kp.data[0, 3, 1], data[0, 2, 1])
    assert ((c == 0) | (c == data[0, 0, 1, 2])).all()           # never a blend with a missing keypoint
    # down to 30 fps from 60: each frame the [1, 2, 1] / 4 mean of its neighbours, a lone missing frame
    # bridged by the two beside it, two missing in a row left missing
    x = torch.arange(9, dtype=torch.float32)
    d60 = torch.stack([x, 2 * x, torch.full_like(x, 0.8)], -1)[None, :, None].repeat(1, 1, 2, 1)   # (1, 9, 2, 3)
    d60[0, 4, 0] = 0                                            # keypoint 0: frame 4 missing
    d60[0, 4:6, 1] = 0                                          # keypoint 1: frames 4 and 5 missing
    kp30 = resample_keypoints(Keypoints(d60, "coco17", 60.0, 100, 100), 30.0)
    assert kp30.frames == 5 and torch.allclose(kp30.data[0, 1, 0], torch.tensor([2.0, 4.0, 0.8]))
    assert torch.allclose(kp30.data[0, 2, 0], torch.tensor([4.0, 8.0, 0.8]))         # bridged: (3 + 5) / 2
    assert kp30.data[0, 2, 1, 2] == 0 and kp30.data[0, 3, 1, 2] > 0


def test_fit_at_60_fps_answers_as_at_30_where_frames_coincide():
    m = walk(T=11)
    kp30 = observe(m)
    kp60 = resample_keypoints(kp30, 60.0)
    cfg = FitConfig(iterations=(40, 40))
    a, b = fit(kp30, CAM, cfg), fit(kp60, CAM, cfg)
    c = fit(resample_keypoints(kp60, 30.0), CAM, cfg)
    assert b.frames == 21 and b.fps == 60.0
    # the 60 fps answer is the 30 fps one of its resampled 2D, at the frames they share
    assert torch.allclose(b.joint_positions()[::2], c.joint_positions(), atol=1e-5)
    # and that 2D is the 30 fps input blurred by [1, 6, 1] / 8 (the interpolated frames averaged in)
    assert (b.joint_positions()[::2] - a.joint_positions()).norm(dim=-1).max() < 0.02      # 9.7 mm measured


def test_reconstruct_at_another_frame_rate(tiny_checkpoint):
    prior = Prior.load(tiny_checkpoint)
    assert prior.fps == 30.0
    kp30, cam = _keypoints(20)
    kp60 = resample_keypoints(kp30, 60.0)
    # (the tiny test model is untrained: its answers to two slightly different 2D inputs differ a lot)
    b = prior.reconstruct(kp60, cam, steps=2, seed=0)
    c = prior.reconstruct(resample_keypoints(kp60, 30.0), cam, steps=2, seed=0)
    assert b.frames == 39 and b.fps == 60.0 and b.camera_height == c.camera_height
    assert torch.allclose(b.joint_positions()[::2], c.joint_positions(), atol=1e-5)
    kp25 = Keypoints(kp30.data[:, :7], kp30.format, 25.0, kp30.width, kp30.height)
    c = prior.reconstruct(kp25, cam, steps=2, seed=0)
    assert c.frames == 7 and c.fps == 25.0 and torch.isfinite(c.joint_positions()).all()


def test_sample_and_inpaint_at_another_frame_rate(tiny_checkpoint):
    from seqprior.synthetic import SyntheticConfig, generate
    prior = Prior.load(tiny_checkpoint)
    a = prior.sample(frames=40, n=1, seed=0, steps=2, fps=60.0)
    assert a.frames == 40 and a.fps == 60.0
    # made at the prior's 30 fps over the same second and a half, then resampled
    b = resample_motion(prior.sample(frames=21, n=1, seed=0, steps=2), 60.0, 40)
    assert torch.allclose(a.root_pos, b.root_pos, atol=1e-6) and torch.allclose(a.rot, b.rot, atol=1e-6)
    motion = resample_motion(generate(1, SyntheticConfig(frames=20), torch.Generator().manual_seed(0))[0], 60.0)
    known = torch.zeros(motion.frames, dtype=torch.bool)
    known[:6] = known[-6:] = True
    out = prior.inpaint(motion, known, seed=0, steps=2)
    assert out.frames == motion.frames and out.fps == 60.0
    assert torch.allclose(out.joint_positions()[known], motion.joint_positions()[known], atol=1e-4)
    assert torch.isfinite(out.joint_positions()).all()


def test_rates_within_one_percent_are_not_resampled(tiny_checkpoint):
    prior = Prior.load(tiny_checkpoint)
    kp30, cam = _keypoints(20)
    ntsc = Keypoints(kp30.data, kp30.format, 29.97, kp30.width, kp30.height)
    a, b = prior.reconstruct(kp30, cam, steps=2, seed=0), prior.reconstruct(ntsc, cam, steps=2, seed=0)
    assert b.frames == 20 and b.fps == 29.97          # not resampled: only the rate in the velocities differs
    assert (a.joint_positions() - b.joint_positions()).norm(dim=-1).max() < 0.01     # 3 mm measured
