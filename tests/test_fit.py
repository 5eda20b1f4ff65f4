import math

import pytest
import torch

from seqprior import metrics
from seqprior.camera import Camera
from seqprior.fit import FitConfig, fit, hinge_penalty, neutral_pose
from seqprior.keypoint_formats import load_format, marker_positions
from seqprior.keypoints import Keypoints
from seqprior.motion import Motion
from seqprior.rotations import axis_rotation, yaw_matrix
from seqprior.skeleton import JOINT_NAMES

J = JOINT_NAMES.index
LIMBS = [J(f"{s}_{n}") for s in ("left", "right") for n in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")]
CAM = Camera.from_image(1920, 1080, focal=2400.0, pitch=-0.1)
CFG = FitConfig(iterations=(100, 100))


def walk(T: int = 20, fps: float = 30.0, yaw: float = 2.4) -> Motion:
    """Our skeleton walking 4.5 m in front of the camera, arms down, legs and arms swinging."""
    t = torch.arange(T, dtype=torch.float32) / fps
    ph = 2 * math.pi * t
    rot = torch.eye(3).repeat(T, 22, 1, 1)
    for side, sign in (("left", 1.0), ("right", -1.0)):
        rot[:, J(f"{side}_hip")] = axis_rotation("X", -0.4 * sign * torch.sin(ph))
        rot[:, J(f"{side}_knee")] = axis_rotation("X", 0.35 * (1 + torch.sin(ph - 1.2 + (sign < 0) * math.pi)))
        rot[:, J(f"{side}_shoulder")] = axis_rotation("Z", torch.full((T,), -1.2 * sign)) @ \
            axis_rotation("Y", 0.3 * torch.sin(ph))
        rot[:, J(f"{side}_elbow")] = axis_rotation("Y", torch.full((T,), -0.4 * sign))
    rot[:, 0] = yaw_matrix(torch.full((T,), yaw))
    fwd = torch.tensor([math.sin(yaw), 0.0, math.cos(yaw)])
    root = torch.tensor([0.2, 0.93 - 1.3, 4.5]) + t[:, None] * fwd * 1.1
    return Motion(root[None], rot[None], torch.zeros(1, T, 4), fps=fps)


def observe(m: Motion, noise: float = 1.0) -> Keypoints:
    pos, glob = m.fk()
    uv, _ = CAM.project(marker_positions(pos, glob, load_format("body25")))
    uv = uv + noise * torch.randn(uv.shape, generator=torch.Generator().manual_seed(0))
    return Keypoints(torch.cat([uv, torch.full_like(uv[..., :1], 0.9)], -1), "body25", m.fps, 1920, 1080)


@pytest.fixture(scope="module")
def case():
    m = walk()
    kp = observe(m)
    return m, kp, fit(kp, CAM, CFG)


def test_fit_recovers_the_pose(case):
    m, kp, out = case
    pa = metrics.pa_mpjpe(out.joint_positions()[:, LIMBS], m.joint_positions()[:, LIMBS])
    assert pa < 40.0, pa
    assert out.batch == 1 and out.frames == 20 and out.fps == 30.0
    feet = out.joint_positions()[:, [J("left_foot"), J("right_foot")], 1]
    assert feet.min() > -0.05 and feet.min() < 0.1          # world frame: ground at y = 0
    assert abs(out.camera_height - 1.3) < 0.3


def test_fit_is_deterministic(case):
    _, kp, out = case
    again = fit(kp, CAM, CFG)
    assert torch.equal(again.root_pos, out.root_pos) and torch.equal(again.rot, out.rot)


def test_frames_without_detection_get_finite_poses():
    m = walk()
    kp = observe(m)
    kp.data[:, 8:13] = 0                                     # five frames with no detection
    out = fit(kp, CAM, CFG)
    joints = out.joint_positions()
    assert torch.isfinite(joints).all()
    # the gap is filled smoothly: no joint jumps more than 15 cm between frames
    assert (joints[1:] - joints[:-1]).norm(dim=-1).max() < 0.15


def test_one_frame_and_init_refinement():
    m = walk(T=1)
    kp = observe(m)
    out = fit(kp, CAM, FitConfig(iterations=(60, 60)))
    assert out.frames == 1 and torch.isfinite(out.joint_positions()).all()
    # refining a given (world-frame) motion with an anchor keeps it close and finite
    m20 = walk()
    kp20 = observe(m20)
    init = fit(kp20, CAM, FitConfig(iterations=(60, 60)))
    ref = fit(kp20, CAM, FitConfig(iterations=(50, 40)), init=init, anchor_weight=1.0)
    assert torch.isfinite(ref.root_pos).all()
    pa = metrics.pa_mpjpe(ref.joint_positions()[:, LIMBS], m20.joint_positions()[:, LIMBS])
    assert pa < 60.0, pa


def test_hinge_penalty_prefers_natural_bends():
    rest = neutral_pose()[None]
    bent, hyper = rest.clone(), rest.clone()
    bent[0, J("left_knee")] = axis_rotation("X", torch.tensor(0.8))
    hyper[0, J("left_knee")] = axis_rotation("X", torch.tensor(-0.8))
    assert hinge_penalty(hyper) > 10 * hinge_penalty(bent)
