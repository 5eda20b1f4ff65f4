"""2D keypoint formats as virtual markers on the skeleton.

Each detector keypoint is a joint plus an offset in that joint's frame:
``marker = p_joint + G_joint @ offset`` (column vectors, see ``seqprior.rotations``). The rest pose is a
T-pose with identity global rotations, so offsets are given in rest-world axes (Y up, +Z forward,
+X the person's left). One table per format in ``assets/keypoints/NAME.json``.

The canonical keypoint set is OpenPose BODY_25 order (25 slots); every format maps its keypoints to
slots (or to none). Keypoints that share a slot share joint and offset across formats, so converting
to canonical loses nothing but the keypoints without a slot.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache

import torch
from torch import Tensor

from .skeleton import ASSETS, JOINT_NAMES, NamedOffsets, rest_joints

FORMATS = ("body25", "coco18", "coco17", "halpe26", "mediapipe33")


@dataclass(frozen=True)
class KeypointFormat(NamedOffsets):
    name: str
    names: tuple[str, ...]
    joints: tuple[int, ...]                              # per keypoint: skeleton joint index
    offsets: tuple[tuple[float, float, float], ...]      # (K, 3) in the joint's frame, metres
    slots: tuple[int, ...]                               # per keypoint: canonical slot, -1 for none
    flip: tuple[int, ...]                                # per keypoint: its left/right mirror index

    @property
    def num_keypoints(self) -> int:
        return len(self.names)


@lru_cache(maxsize=None)
def load_format(name: str) -> KeypointFormat:
    """Read ``assets/keypoints/NAME.json``. Raises ValueError for an unknown format."""
    if name not in FORMATS:
        raise ValueError(f"unknown keypoint format {name!r}; expected one of {', '.join(FORMATS)}")
    path = ASSETS / "keypoints" / f"{name}.json"
    data = json.loads(path.read_text())
    kps = data["keypoints"]
    flip = list(range(len(kps)))
    for a, b in data["flip"]:
        flip[a], flip[b] = b, a
    return KeypointFormat(
        name=data["name"],
        names=tuple(k["name"] for k in kps),
        joints=tuple(JOINT_NAMES.index(k["joint"]) for k in kps),
        offsets=tuple(tuple(float(v) for v in k["offset"]) for k in kps),
        slots=tuple(-1 if k["slot"] is None else int(k["slot"]) for k in kps),
        flip=tuple(flip),
    )


CANONICAL = load_format("body25")
NUM_CANONICAL = CANONICAL.num_keypoints
CALIBRATION = ASSETS / "keypoints" / "calibration.json"


@lru_cache(maxsize=None)
def calibrated(fmt: KeypointFormat) -> KeypointFormat:
    """``fmt`` as a model of real keypoints on our skeleton: each keypoint in a canonical slot moved
    by that slot's mean displacement (in its joint's frame) from our marker to where a real body
    (the mocap source skeleton) puts it, ``assets/keypoints/calibration.json`` (written by
    ``python -m seqprior.mocap_markers``). Our skeleton's proportions and joint centres are not a
    real body's; the fit explains real 2D by these markers."""
    data = json.loads(CALIBRATION.read_text())
    if list(data["names"]) != list(CANONICAL.names):
        raise ValueError(f"{CALIBRATION}: its keypoint names are not the canonical ones")
    d = data["displacement"]
    offsets = tuple(o if s < 0 else tuple(a + b for a, b in zip(o, d[s])) for o, s in zip(fmt.offsets, fmt.slots))
    return KeypointFormat(fmt.name, fmt.names, fmt.joints, offsets, fmt.slots, fmt.flip)


# Keypoints whose place on the body 2D sources disagree on: a detector's hips sit above and outside
# the hip joints (as our markers do), a converter from mocap puts them on the joints; its neck, heels and
# toes on the neck, ankle and toe joints. Per group: (canonical slot name, the joint it may sit on).
CONVENTION_GROUPS = (
    (("MidHip", "pelvis"), ("RHip", "right_hip"), ("LHip", "left_hip")),
    (("Neck", "neck"),),
    (("LBigToe", "left_foot"), ("LSmallToe", "left_foot"), ("LHeel", "left_ankle"),
     ("RBigToe", "right_foot"), ("RSmallToe", "right_foot"), ("RHeel", "right_ankle")),
)
FOOT_CONVENTION_SLOTS = tuple(CANONICAL.names.index(name) for name, _ in CONVENTION_GROUPS[2])   # heels and toes


@lru_cache(maxsize=None)
def convention_shifts() -> Tensor:
    """Per ``CONVENTION_GROUPS`` group, the displacement of each canonical marker from where ours sits to
    the joint it may sit on instead, in the frame of the joint it rides on (rest pose: identity frames, so
    rest-world axes), zero outside the group. -> (G, 25, 3) metres."""
    rest = rest_joints().double()
    ours = rest_markers(CANONICAL, rest.dtype)                                       # (25, 3)
    out = torch.zeros(len(CONVENTION_GROUPS), NUM_CANONICAL, 3, dtype=rest.dtype)
    for g, group in enumerate(CONVENTION_GROUPS):
        for name, joint in group:
            k = CANONICAL.names.index(name)
            out[g, k] = rest[JOINT_NAMES.index(joint)] - ours[k]
    return out.float()


def mirror_canonical(x: Tensor) -> Tensor:
    """Per-keypoint vectors in canonical slots seen in a mirror (x -> -x, the gravity-view frame or a
    joint's frame conjugated by diag(-1, 1, 1)): each slot takes its left/right partner's vector with x
    negated. (..., 25, 3) -> (..., 25, 3)."""
    return x[..., list(CANONICAL.flip), :] * x.new_tensor([-1.0, 1.0, 1.0])


def marker_positions(joint_pos: Tensor, glob_rot: Tensor, fmt: KeypointFormat,
                     scale: Tensor | None = None, residual: Tensor | None = None) -> Tensor:
    """3D keypoints from a posed skeleton.

    joint_pos: (..., 22, 3); glob_rot: (..., 22, 3, 3) global joint rotations (from FK);
    scale: optional (...,) multiplier of the offsets (overall body size); residual: optional
    (..., K, 3) per-marker displacements in the same joint frames, added to the (scaled) offsets
    (``mocap_markers.marker_residuals``). Returns (..., K, 3).
    """
    idx = list(fmt.joints)
    off = fmt.offsets_tensor(joint_pos.dtype, joint_pos.device)               # (K, 3)
    if scale is not None:
        off = off * scale[..., None, None]                                     # (..., K, 3)
    if residual is not None:
        off = off + residual.to(off)                                           # (..., K, 3)
    return joint_pos[..., idx, :] + (glob_rot[..., idx, :, :] @ off[..., None])[..., 0]


def rest_markers(fmt: KeypointFormat, dtype: torch.dtype = torch.float32) -> Tensor:
    """The format's markers on our skeleton in its rest pose (identity global rotations). -> (K, 3)."""
    eye = torch.eye(3, dtype=dtype).expand(len(JOINT_NAMES), 3, 3)
    return marker_positions(rest_joints().to(dtype), eye, fmt)


def to_canonical(kp: Tensor, fmt: KeypointFormat) -> Tensor:
    """(..., K, C) keypoints in ``fmt`` order -> (..., 25, C) in canonical slots; zeros (so
    confidence 0) in the slots the format lacks."""
    K, C = kp.shape[-2:]
    if K != fmt.num_keypoints:
        raise ValueError(f"to_canonical: format {fmt.name} has {fmt.num_keypoints} keypoints, got {K}")
    src = [i for i, s in enumerate(fmt.slots) if s >= 0]
    dst = [fmt.slots[i] for i in src]
    out = kp.new_zeros(*kp.shape[:-2], NUM_CANONICAL, C)
    out[..., dst, :] = kp[..., src, :]
    return out


def canonical_mask(fmt: KeypointFormat) -> Tensor:
    """(25,) bool: the canonical slots ``fmt`` provides."""
    mask = torch.zeros(NUM_CANONICAL, dtype=torch.bool)
    mask[[s for s in fmt.slots if s >= 0]] = True
    return mask
