"""BVH parsing, forward kinematics and retargeting to the 22-joint skeleton."""
import math
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from seqprior.bvh import (LIMB_JOINTS, BVHError, bvh_forward_kinematics, guess_unit_scale, load_bvh_dir,
                          read_bvh, resample, retarget)
from seqprior.motion import Motion
from seqprior.rotations import geodesic_angle
from seqprior.skeleton import SKELETON

CMU = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"
needs_cmu = pytest.mark.skipif(not (CMU / "08_01.bvh").exists(), reason="CMU clips not present")

# Root order YXZ, arm XZY, hand with position channels and a 4-channel list, an End Site.
HEADER = """HIERARCHY
ROOT root
{
\tOFFSET 0 0 0
\tCHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
\tJOINT arm
\t{
\t\tOFFSET 10 0 0
\t\tCHANNELS 3 Xrotation Zrotation Yrotation
\t\tJOINT hand
\t\t{
\t\t\tOFFSET 0 0 0
\t\t\tCHANNELS 4 Xposition Yposition Zposition Zrotation
\t\t\tEnd Site
\t\t\t{
\t\t\t\tOFFSET 0 5 0
\t\t\t}
\t\t}
\t}
}
MOTION
"""
FRAMES = ["1 2 3 90 0 0   0 90 0   0 4 0 0", "0 0 0 90 90 0   0 0 0   0 4 0 0"]


def write(tmp_path, frames=FRAMES, declared=None, name="clip.bvh"):
    text = HEADER + f"Frames: {declared or len(frames)}\nFrame Time: 0.04\n" + "\n".join(frames) + "\n"
    path = tmp_path / name
    path.write_bytes(text.replace("\n", "\r\n").encode())  # Windows line ends
    return path


def test_parse_synthetic(tmp_path):
    clip = read_bvh(write(tmp_path))
    assert clip.names == ["root", "arm", "hand"] and clip.parents == [-1, 0, 1]
    assert clip.channels[1] == ["Xrotation", "Zrotation", "Yrotation"] and len(clip.channels[2]) == 4
    np.testing.assert_allclose(clip.offsets[1], [10, 0, 0])
    np.testing.assert_allclose(clip.end_sites[2], [0, 5, 0])
    assert clip.motion.shape == (2, 13) and clip.frame_time == pytest.approx(0.04) and clip.reference is None


def test_fk_by_hand(tmp_path):
    pos, glob = bvh_forward_kinematics(read_bvh(write(tmp_path)), unit_scale=1.0)
    # frame 0: Ry(90) takes x to -z, so the arm is at root + (0, 0, -10); the arm's Rz(90) takes the
    # hand's position channels (0, 4, 0) to (-4, 0, 0), which Ry(90) takes to (0, 0, 4).
    expect0 = [[1, 2, 3], [1, 2, -7], [1, 2, -3]]
    # frame 1: R_root = Ry(90) @ Rx(90) (the channel order): (0, 4, 0) -> (0, 0, 4) -> (4, 0, 0).
    # The other order, Rx @ Ry, would put the hand at (0, 0, -6).
    expect1 = [[0, 0, 0], [0, 0, -10], [4, 0, -10]]
    torch.testing.assert_close(pos, torch.tensor([expect0, expect1], dtype=torch.float64), atol=1e-9, rtol=0)
    torch.testing.assert_close(glob @ glob.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(2, 3, 3, 3))


@pytest.mark.parametrize("frames, declared, problem", [
    (FRAMES[:1], 2, "truncated"),
    (FRAMES, 1, "frame count mismatch"),
    ([FRAMES[0], "0 0 0 90 90 0 0 0 0 0 4 0"], None, "expected 13"),
    ([FRAMES[0], "0 0 0 90 9x0 0 0 0 0 0 4 0 0"], None, "bad number"),
])
def test_errors(tmp_path, frames, declared, problem):
    path = write(tmp_path, frames, declared)
    with pytest.raises(BVHError, match=problem) as e:
        read_bvh(path)
    assert str(path) in str(e.value) and "\n" not in str(e.value)


def test_truncated_hierarchy(tmp_path):
    path = tmp_path / "cut.bvh"
    path.write_text(HEADER[:HEADER.index("JOINT hand")])
    with pytest.raises(BVHError, match="truncated"):
        read_bvh(path)


def test_reference_frame(tmp_path):
    frames = ["0 0 0 0 0 0 0 -21 0 0 0 0 0"] + [f.replace("90", "90.5") for f in FRAMES]
    path = write(tmp_path, frames)
    clip = read_bvh(path)
    assert clip.frames == 2 and clip.reference is not None and clip.reference[7] == -21
    assert read_bvh(path, skip_first_frame=False).frames == 3
    assert read_bvh(write(tmp_path, FRAMES)).frames == 2  # integral frame 1 too: nothing to drop
    assert read_bvh(path, max_frames=1).frames == 1


def test_resample_linear():
    x = torch.arange(9, dtype=torch.float64)[:, None] * 2.0                  # 120 fps ramp
    torch.testing.assert_close(resample(x, 120.0, 30.0), torch.tensor([[0.0], [8.0], [16.0]], dtype=torch.float64))
    assert resample(x, 120.0, 50.0).shape[0] == 4                             # t = 0, .02, .04, .06 s


@needs_cmu
@pytest.mark.parametrize("unit", [0.056444, 1.0, 0.01, 0.0254])
def test_unit_guess(unit):
    """The CMU skeleton rewritten in metres, cm and inches is recognised in each."""
    clip = read_bvh(CMU / "08_01.bvh", max_frames=2)
    k = 0.056444 / unit
    clip = replace(clip, offsets=clip.offsets * k, end_sites={j: e * k for j, e in clip.end_sites.items()})
    assert guess_unit_scale(clip) == pytest.approx(unit)


@needs_cmu
@pytest.mark.parametrize("name", ["08_01", "05_02", "01_01"])
def test_retarget_cmu(name):
    """Tolerance: the 12 limb joints within 35 mm on average, all 22 within 30 mm (measured limbs 21, 29, 21 mm,
    all 19, 23, 18 mm for these first 200 frames; the elbows carry
    most of it: CMU's forearm is 0.18 m to its upper arm's 0.28 m, ours 0.22 to 0.23 under one arm scale)."""
    motion, info = retarget(read_bvh(CMU / f"{name}.bvh", max_frames=200), fps=30.0)
    assert isinstance(motion, Motion) and motion.batch == 1 and motion.frames == 50 and motion.fps == 30.0
    pos = motion.joint_positions().double()
    torch.testing.assert_close(pos, info["retargeted"], atol=1e-4, rtol=0)
    err = (pos - info["target_positions"]).norm(dim=-1)
    assert err[:, list(LIMB_JOINTS)].mean() < 0.035 and err.mean() < 0.030
    assert pos[:, list(SKELETON.contact_joints), 1].min() > -1e-4        # feet never below the ground
    overall, torso, arms, legs = info["scales"].tolist()
    assert 0.9 < overall < 1.1 and 0.55 < torso < 0.8 and 0.85 < arms < 1.1 and 0.95 < legs < 1.15


@needs_cmu
def test_walk_contacts():
    motion, _ = retarget(read_bvh(CMU / "08_01.bvh"), fps=30.0)
    c = motion.contacts[0]
    assert c.mean() > 0.15 and (c[:, :2].amax(1) > 0).any() and (c[:, 2:].amax(1) > 0).any()
    both_off = (c[:, :2].amax(1) == 0) & (c[:, 2:].amax(1) == 0)
    assert both_off.float().mean() < 0.5                                    # a walk mostly has a foot down


@needs_cmu
def test_reference_pose_is_our_rest():
    """The CMU T-pose frame, retargeted, has the end joints' global rotations at identity (the source's
    twist is read relative to its T-pose) and straight knees and elbows."""
    clip = read_bvh(CMU / "08_01.bvh", max_frames=2)
    tpose = replace(clip, motion=np.repeat(clip.reference[None], 2, 0))
    motion, _ = retarget(tpose, fps=30.0)
    glob = motion.fk()[1][0, 0]
    ends = [SKELETON.index(n) for n in ("head", "left_wrist", "right_wrist", "left_foot", "right_foot")]
    torch.testing.assert_close(glob[ends], torch.eye(3).expand(5, 3, 3), atol=1e-4, rtol=0)
    bends = [SKELETON.index(n) for n in ("left_knee", "right_knee", "left_elbow", "right_elbow")]
    angle = geodesic_angle(motion.rot[0, 0, bends], torch.eye(3).expand(4, 3, 3))
    assert angle.max() < math.radians(10)


@needs_cmu
def test_load_dir(tmp_path):
    (tmp_path / "a" / "b").mkdir(parents=True)
    shutil.copy(CMU / "09_01.bvh", tmp_path / "a" / "b" / "run.bvh")
    write(tmp_path / "a", FRAMES[:1], 2, "broken.bvh")
    with pytest.warns(UserWarning, match="broken.bvh"):
        motions = load_bvh_dir(tmp_path, fps=30.0, max_frames=40)
    assert len(motions) == 1 and motions[0].frames == 10
    (tmp_path / "empty").mkdir()
    with pytest.raises(BVHError, match="no .bvh"):
        load_bvh_dir(tmp_path / "empty")


def test_solve_rotations_recovers_a_pose_with_or_without_its_root_rotation():
    from seqprior.bvh import solve_rotations
    from seqprior.rotations import axis_angle_to_matrix
    from seqprior.skeleton import forward_kinematics, scaled_offsets
    g = torch.Generator().manual_seed(0)
    T = 4
    local = axis_angle_to_matrix(0.5 * torch.randn(T, 22, 3, generator=g, dtype=torch.float64))
    root = torch.randn(T, 3, generator=g, dtype=torch.float64)
    offsets = scaled_offsets(torch.tensor([1.0, 0.9, 1.1, 1.05], dtype=torch.float64))
    pos, glob = forward_kinematics(root, local, offsets)
    rest = torch.eye(3, dtype=torch.float64).expand(T, 22, 3, 3)
    for root_rot in (glob[:, 0], None):                     # None: the root is aimed through hips and spine
        _, got = solve_rotations(pos, root_rot, root, rest, offsets)
        assert torch.allclose(got, pos, atol=1e-9)


# our joints under Mixamo's / LAFAN1's names: the same topology (Mixamo's three spine joints for ours)
RIG_NAMES = {"pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "spine1": "Spine",
             "left_knee": "LeftLeg", "right_knee": "RightLeg", "spine2": "Spine1", "left_ankle": "LeftFoot",
             "right_ankle": "RightFoot", "spine3": "Spine2", "left_foot": "LeftToeBase",
             "right_foot": "RightToeBase", "neck": "Neck", "left_collar": "LeftShoulder",
             "right_collar": "RightShoulder", "head": "Head", "left_shoulder": "LeftArm",
             "right_shoulder": "RightArm", "left_elbow": "LeftForeArm", "right_elbow": "RightForeArm",
             "left_wrist": "LeftHand", "right_wrist": "RightHand"}


def _rig_bvh(path, names: dict, frames: int = 20, prefix: str = "") -> None:
    """A BVH of our rest skeleton (in cm) under other joint names, random joint angles up to 25 deg."""
    from seqprior.skeleton import JOINT_NAMES, PARENTS, rest_joints
    rest = rest_joints().double().numpy() * 100.0
    kids = {j: [c for c, p in enumerate(PARENTS) if p == j] for j in range(22)}

    def block(j: int, depth: int) -> list[str]:
        pad, off = "\t" * depth, rest[j] - (rest[PARENTS[j]] if PARENTS[j] >= 0 else 0)
        head = f"{pad}{'ROOT' if j == 0 else 'JOINT'} {prefix}{names[JOINT_NAMES[j]]}"
        chans = "6 Xposition Yposition Zposition Zrotation Xrotation Yrotation" if j == 0 else \
            "3 Zrotation Xrotation Yrotation"
        lines = [head, pad + "{", f"{pad}\tOFFSET {off[0]:.4f} {off[1]:.4f} {off[2]:.4f}", f"{pad}\tCHANNELS {chans}"]
        for c in kids[j]:
            lines += block(c, depth + 1)
        if not kids[j]:
            lines += [f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET 0 5 0", pad + "\t}"]
        return lines + [pad + "}"]
    g = np.random.default_rng(0)
    rows = []
    for t in range(frames):
        root = [2.0 * t, 95.0, 0.0] + g.uniform(-25, 25, 3).tolist()
        rows.append(" ".join(f"{v:.4f}" for v in root + g.uniform(-25, 25, 3 * 21).tolist()))
    text = "HIERARCHY\n" + "\n".join(block(0, 0)) + f"\nMOTION\nFrames: {frames}\nFrame Time: 0.0333333333333\n"
    path.write_text(text + "\n".join(rows) + "\n")


@pytest.mark.parametrize("rig,toe", [("mixamo", "ToeBase"), ("lafan1", "Toe")])
def test_mixamo_and_lafan1_rigs_retarget(tmp_path, rig, toe):
    names = {**RIG_NAMES, "left_foot": "Left" + toe, "right_foot": "Right" + toe}
    _rig_bvh(tmp_path / "clip.bvh", names, prefix="mixamorig:" if rig == "mixamo" else "")
    motion, info = retarget(read_bvh(tmp_path / "clip.bvh"), fps=30.0)
    assert info["table"] == rig and motion.frames == 20
    assert info["error_limbs_mean"] < 0.01 and info["error_limbs_max"] < 0.03, info["error_limbs_max"]


def test_retarget_report_of_a_folder_without_clips_says_so(tmp_path):
    from seqprior.bvh import retarget_report
    with pytest.raises(BVHError, match="no .bvh files"):
        retarget_report(tmp_path)
