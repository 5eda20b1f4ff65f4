"""Ground-truth keypoints from a source mocap skeleton (CMU-style BVH joint names).

The benchmark's 2D comes from the source skeleton's own joints, not from our retargeted skeleton,
so the body differs from ours as a real person's would. Each keypoint of a format is its anchor
(the source joint it rides on, or the mean of several: the OpenPose neck is the midpoint of the
shoulders, the hips are placed from the hip joints) plus its offset from that anchor in our rest
pose, turned by the frame of the joint it rides on (``CMU_JOINTS``, ``ANCHORS``). Frames come from
the source's global rotations when given (CMU's zero pose is a T-pose facing +Z like ours, so
rest-frame offsets apply as they are), else from positions: two bone directions per joint, matched
to the same directions in our rest pose.
"""
from __future__ import annotations

import json
from pathlib import Path

import torch
from torch import Tensor

from .keypoint_formats import CANONICAL, load_format, marker_positions, rest_markers
from .skeleton import JOINT_NAMES, rest_joints

LIMB_JOINTS = ("left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle",
               "left_shoulder", "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist")
# Our joints -> CMU (cgspeed BVH) joints, for the joints BODY_25 markers hang on. CMU's zero pose is a
# T-pose facing +Z with the left side at +X, like ours, so our rest-frame offsets apply as they are.
CMU_JOINTS = {"pelvis": "Hips", "left_hip": "LeftUpLeg", "right_hip": "RightUpLeg", "left_knee": "LeftLeg",
              "right_knee": "RightLeg", "left_ankle": "LeftFoot", "right_ankle": "RightFoot",
              "left_foot": "LeftToeBase", "right_foot": "RightToeBase", "neck": "Neck1", "head": "Head",
              "left_shoulder": "LeftArm", "right_shoulder": "RightArm", "left_elbow": "LeftForeArm",
              "right_elbow": "RightForeArm", "left_wrist": "LeftHand", "right_wrist": "RightHand"}
# Markers placed relative to other joints than the one they ride on: the OpenPose neck is the midpoint of
# the shoulders, the hip keypoints sit a fixed step from the hip joints (CMU's hip joints are not ours).
ANCHORS = {"Neck": ("left_shoulder", "right_shoulder"), "MidHip": ("left_hip", "right_hip"),
           "LHip": ("left_hip",), "RHip": ("right_hip",)}
FEET = ("left_ankle", "left_foot", "right_ankle", "right_foot")   # the contact joints, in contact order
# our joint -> the two directions (from, to joints) that define its frame when only positions are known
FRAME_AXES = {
    "head": (("neck", "head"), ("right_shoulder", "left_shoulder")),
    "neck": (("pelvis", "neck"), ("right_shoulder", "left_shoulder")),
    "left_ankle": (("left_ankle", "left_foot"), ("right_hip", "left_hip")),
    "left_foot": (("left_ankle", "left_foot"), ("right_hip", "left_hip")),
    "right_ankle": (("right_ankle", "right_foot"), ("right_hip", "left_hip")),
    "right_foot": (("right_ankle", "right_foot"), ("right_hip", "left_hip")),
}
TORSO_AXES = (("pelvis", "neck"), ("right_hip", "left_hip"))            # every other joint


def _source_index(names: list[str], ours: str) -> int:
    src = CMU_JOINTS.get(ours)
    if src not in names:
        raise ValueError(f"mocap_markers.py: source skeleton has no joint {src!r} (for our {ours!r})")
    return names.index(src)


def source_joints(pos: Tensor, names: list[str], joints: tuple[str, ...]) -> Tensor:
    """Source positions of our named joints. pos (F, Jb, 3) -> (F, len(joints), 3)."""
    return pos[:, [_source_index(names, j) for j in joints]]


def source_limb_joints(pos: Tensor, names: list[str]) -> Tensor:
    """The 12 limb joints (``LIMB_JOINTS`` order: hips, knees, ankles, shoulders, elbows,
    wrists, left then right). pos (F, Jb, 3) -> (F, 12, 3)."""
    return source_joints(pos, names, LIMB_JOINTS)


def source_feet(pos: Tensor, names: list[str]) -> Tensor:
    """Ankles and toes in contact order (left ankle, left foot, right ankle, right foot). -> (F, 4, 3)."""
    return source_joints(pos, names, FEET)


def _frame(a: Tensor, b: Tensor) -> Tensor:
    """Orthonormal frame, first axis along a, second in the (a, b) plane. (..., 3) x2 -> (..., 3, 3)."""
    e1 = torch.nn.functional.normalize(a, dim=-1)
    e2 = torch.nn.functional.normalize(b - (b * e1).sum(-1, keepdim=True) * e1, dim=-1)
    return torch.stack([e1, e2, torch.linalg.cross(e1, e2)], -1)


def frames_from_positions(pos: Tensor, names: list[str], joint: str) -> Tensor:
    """Global rotation of our ``joint`` estimated from source positions: the rotation taking its two
    frame directions in our rest pose to the same directions in the source. -> (F, 3, 3)."""
    (a0, a1), (b0, b1) = FRAME_AXES.get(joint, TORSO_AXES)
    rest = rest_joints().to(pos.dtype)
    p = lambda n: pos[:, _source_index(names, n)]  # noqa: E731
    r = lambda n: rest[JOINT_NAMES.index(n)]      # noqa: E731
    cur = _frame(p(a1) - p(a0), p(b1) - p(b0))
    ref = _frame(r(a1) - r(a0), r(b1) - r(b0))
    return cur @ ref.T


def source_keypoints(pos: Tensor, names: list[str], fmt_name: str = "body25",
                     glob: Tensor | None = None, shift: Tensor | None = None) -> Tensor:
    """3D virtual markers of a format from a source skeleton.

    pos: (F, Jb, 3) source joint positions (metres, Y up); names: the source joint names;
    glob: optional (F, Jb, 3, 3) source global rotations (``bvh.bvh_forward_kinematics``);
    shift: optional (25, 3) per canonical slot, added to the offsets (e.g. the sum of
    ``keypoint_formats.convention_shifts``: keypoints on the joints).
    Returns (F, K, 3) for the format's K keypoints.
    """
    fmt = load_format(fmt_name)
    rest = rest_joints().to(pos.dtype)
    markers = rest_markers(fmt, pos.dtype)
    out = []
    for k, j in enumerate(fmt.joints):
        ours = JOINT_NAMES[j]
        slot = fmt.slots[k]
        anchors = ANCHORS.get(CANONICAL.names[slot], (ours,)) if slot >= 0 else (ours,)
        offset = markers[k] - rest[[JOINT_NAMES.index(a) for a in anchors]].mean(0)
        if shift is not None and slot >= 0:
            offset = offset + shift[slot].to(offset)
        base = source_joints(pos, names, anchors).mean(1)
        R = frames_from_positions(pos, names, ours) if glob is None else glob[:, _source_index(names, ours)]
        out.append(base + (R.to(pos.dtype) @ offset[:, None])[..., 0])
    return torch.stack(out, 1)


def marker_residuals(joint_pos: Tensor, glob_rot: Tensor, scale: Tensor, src_pos: Tensor, names: list[str],
                     src_glob: Tensor | None = None) -> Tensor:
    """Where the source skeleton puts the canonical markers, relative to where ours does: the
    displacement of each ``source_keypoints`` marker from ours, in the frame of the joint it rides on
    (so it follows any posing, mirroring or camera of the retargeted motion; ``project_markers``).
    joint_pos (T, 22, 3), glob_rot (T, 22, 3, 3): our retargeted skeleton; scale (T,) its marker scale;
    src_pos (T, Jb, 3), src_glob (T, Jb, 3, 3): the source in the same frame. -> (T, 25, 3)."""
    ours = marker_positions(joint_pos, glob_rot, CANONICAL, scale)                   # (T, 25, 3)
    src = source_keypoints(src_pos, names, CANONICAL.name, src_glob).to(ours)
    R = glob_rot[:, list(CANONICAL.joints)]                                          # (T, 25, 3, 3)
    return (R.transpose(-1, -2) @ (src - ours)[..., None])[..., 0]


def write_calibration(folder: str | Path, exclude: tuple[str, ...] = (), path: str | Path | None = None,
                      fps: float = 30.0) -> Tensor:
    """The marker calibration of ``keypoint_formats.calibrated``: the mean ``marker_residuals`` over
    every frame of the .bvh clips below ``folder`` (file stems in ``exclude`` left out, e.g. the
    benchmark's held-out clips), written as JSON to ``path`` (default the shipped asset). -> (25, 3)."""
    from .data import load_clips
    from .keypoint_formats import CALIBRATION
    clips = {k: r for k, (_, r) in load_clips(str(folder), fps).items() if k not in exclude and r is not None}
    if not clips:
        raise ValueError(f"{folder}: no clip with a known source skeleton to calibrate on")
    res = torch.cat(list(clips.values())).double()                                   # (N, 25, 3)
    mean = res.mean(0)
    Path(path or CALIBRATION).write_text(json.dumps({
        "what": "mean displacement (metres, in the frame of the joint each marker rides on) from our "
                "canonical markers to the mocap source skeleton's, over the clips listed",
        "clips": sorted(clips), "frames": res.shape[0], "names": list(CANONICAL.names),
        "displacement": [[round(v, 5) for v in row] for row in mean.tolist()]}, indent=1))
    return mean


if __name__ == "__main__":
    import argparse
    ap = argparse.ArgumentParser(prog="python -m seqprior.mocap_markers",
                                 description="write the marker calibration (keypoint_formats.calibrated)")
    ap.add_argument("bvh_dir", type=Path)
    ap.add_argument("--exclude", default="", help="comma-separated clip stems left out")
    ap.add_argument("-o", "--out", type=Path, help="JSON path (default: the shipped asset)")
    a = ap.parse_args()
    try:
        d = write_calibration(a.bvh_dir, tuple(x for x in a.exclude.split(",") if x), a.out)
    except ValueError as e:                    # DataError, BVHError: a folder without readable clips
        ap.error(str(e))
    print(f"mean displacement {float(d.norm(dim=-1).mean()) * 1000:.1f} mm over {len(d)} markers")
