"""The motion container and the one canonical feature layout.

Layout of a motion feature vector, per frame (D = 139), batch-first ``(B, T, D)`` everywhere:
``[root position (3) | root orientation 6D (6) | 21 local joint rotations 6D (126) | foot contacts (4)]``
Positions are in the gravity-view frame (Y up, metres, static camera at the origin looking along +Z
projected on the ground); contacts are in [0, 1] for left_ankle, left_foot, right_ankle, right_foot.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import torch
from torch import Tensor

from .rotations import axis_angle_to_matrix, matrix_to_axis_angle, matrix_to_rot6d, rot6d_to_matrix
from .skeleton import NUM_JOINTS, NUM_SCALES, SKELETON, forward_kinematics, global_to_local, scaled_offsets

ROOT_POS = slice(0, 3)
ROOT_ROT = slice(3, 9)
LOCAL_ROT = slice(9, 9 + 6 * (NUM_JOINTS - 1))
CONTACTS = slice(LOCAL_ROT.stop, LOCAL_ROT.stop + 4)
ROTATIONS = slice(ROOT_ROT.start, LOCAL_ROT.stop)   # all 22 joints' 6D, root first
FEATURE_DIM = CONTACTS.stop
NUM_CONTACTS = 4


def pack_features(root_pos: Tensor, rot: Tensor, contacts: Tensor) -> Tensor:
    """(..., T, 3), (..., T, J, 3, 3), (..., T, 4) -> (..., T, D)."""
    r6 = matrix_to_rot6d(rot).flatten(-2)                                  # (..., T, J*6)
    return torch.cat([root_pos, r6, contacts], dim=-1)


def unpack_features(x: Tensor) -> tuple[Tensor, Tensor, Tensor]:
    """(..., T, D) -> root_pos (..., T, 3), rot (..., T, J, 3, 3), contacts (..., T, 4)."""
    r6 = x[..., ROTATIONS].unflatten(-1, (NUM_JOINTS, 6))
    return x[..., ROOT_POS], rot6d_to_matrix(r6), x[..., CONTACTS]


def feature_joint_mask(joint_mask: Tensor) -> Tensor:
    """Expand a per-joint mask to features: (..., J) bool -> (..., D) bool. A joint's rotation is
    known when the joint is; the root position goes with the pelvis; contacts with the feet."""
    root = joint_mask[..., :1]
    rot = joint_mask.repeat_interleave(6, dim=-1)
    feet = joint_mask[..., list(SKELETON.contact_joints)]
    return torch.cat([root.expand(*root.shape[:-1], 3), rot, feet], dim=-1)


@dataclass
class Motion:
    """A batch of motions. root_pos (B, T, 3), rot (B, T, J, 3, 3) local (rot[:, :, 0] = root),
    contacts (B, T, 4), scales (B, 4) bone-length scales, fps. World frame: Y up, metres; a
    reconstruction's world has the ground at y = 0 and its camera at (0, camera_height, 0)."""
    root_pos: Tensor
    rot: Tensor
    contacts: Tensor
    scales: Tensor = field(default=None)
    fps: float = 30.0
    camera_height: float | None = None   # where the static camera sits above the ground (world frame), if known

    def __post_init__(self):
        if self.root_pos.dim() == 2:  # a single motion: add the batch dim
            self.root_pos, self.rot, self.contacts = self.root_pos[None], self.rot[None], self.contacts[None]
            if self.scales is not None and self.scales.dim() == 1:
                self.scales = self.scales[None]
        B, T, J, _, _ = self.rot.shape
        if J != NUM_JOINTS or self.root_pos.shape != (B, T, 3) or self.contacts.shape != (B, T, 4):
            raise ValueError(f"Motion: inconsistent shapes {tuple(self.root_pos.shape)}, "
                             f"{tuple(self.rot.shape)}, {tuple(self.contacts.shape)}")
        if self.scales is None:
            self.scales = torch.ones(B, NUM_SCALES, dtype=self.root_pos.dtype, device=self.root_pos.device)

    @property
    def batch(self) -> int:
        return self.root_pos.shape[0]

    @property
    def frames(self) -> int:
        return self.root_pos.shape[1]

    @classmethod
    def from_features(cls, x: Tensor, scales: Tensor | None = None, fps: float = 30.0) -> "Motion":
        """x: (B, T, D) features."""
        root, rot, contacts = unpack_features(x)
        return cls(root, rot, contacts.clamp(0, 1), scales, fps)

    def features(self) -> Tensor:
        """(B, T, D)."""
        return pack_features(self.root_pos, self.rot, self.contacts)

    def offsets(self) -> Tensor:
        """(B, 1, J, 3) bone offsets for this motion's scales."""
        return scaled_offsets(self.scales)[:, None]

    def fk(self) -> tuple[Tensor, Tensor]:
        """World joint positions (B, T, J, 3) and global rotations (B, T, J, 3, 3)."""
        return forward_kinematics(self.root_pos, self.rot, self.offsets())

    def joint_positions(self) -> Tensor:
        """(T, J, 3) for a single motion, (B, T, J, 3) for a batch. World, metres."""
        pos = self.fk()[0]
        return pos[0] if self.batch == 1 else pos

    def __getitem__(self, i) -> "Motion":
        sl = slice(i, i + 1) if isinstance(i, int) else i
        return Motion(self.root_pos[sl], self.rot[sl], self.contacts[sl], self.scales[sl], self.fps, self.camera_height)

    def detach(self) -> "Motion":
        return replace(self, root_pos=self.root_pos.detach(), rot=self.rot.detach(),
                       contacts=self.contacts.detach(), scales=self.scales.detach())

    def save_bvh(self, path) -> list:
        """Write each motion of the batch as a BVH file (``bvh_export``: one person per file, ``path``
        itself for one, ``NAME_0.bvh``, ``NAME_1.bvh``, ... for several). Returns the paths."""
        from .bvh_export import write_bvh
        return write_bvh(path, self)

    def save_usd(self, path, camera=None, names=None, present=None) -> None:
        """Write every motion of the batch as one person (SkelRoot) of a USD stage; present (B, T) bool
        (e.g. ``Keypoints.present()``): each person invisible where False."""
        from .usd_export import write_usd
        write_usd(path, self, camera=camera, names=names, present=present)


MIN_DEPTH = 0.1  # m: the root is kept in front of the camera in the model's space


def smooth_in_time(x: Tensor, passes: int) -> Tensor:
    """``passes`` passes of the [1, 2, 1] / 4 filter along time, ends replicated. (B, T, ...) -> same."""
    for _ in range(passes):
        prev = torch.cat([x[:, :1], x[:, :-1]], 1)
        nxt = torch.cat([x[:, 1:], x[:, -1:]], 1)
        x = 0.25 * prev + 0.5 * x + 0.25 * nxt
    return x


def smooth_rotations(R: Tensor, passes: int) -> Tensor:
    """``passes`` passes of the [1, 2, 1] / 4 filter along time on the rotation group: each frame turned
    by the weighted mean of its neighbours' rotations relative to it, R_t exp((log(R_t^T R_t-1) +
    log(R_t^T R_t+1)) / 4), ends replicated. A neighbour that differs by a twist about a bone turns the
    frame about that bone only, so the joints below stay put (averaging 6D vectors made a half-turn
    twist between two frames a bend: a wrist 0.96 m off for a frame). (B, T, ..., 3, 3) -> same."""
    if R.shape[1] < 2:
        return R
    for _ in range(passes):
        step = matrix_to_axis_angle(R[:, :-1].transpose(-1, -2) @ R[:, 1:])      # log(R_t^T R_t+1), T-1
        zero = torch.zeros_like(step[:, :1])
        # log(R_t^T R_t-1) = -log(R_t-1^T R_t): one log per pass
        mean = 0.25 * (torch.cat([step, zero], 1) - torch.cat([zero, step], 1))
        R = R @ axis_angle_to_matrix(mean)
    return R


def smooth_motion(motion: Motion, passes: int) -> Motion:
    """``smooth_in_time`` over root positions and ``smooth_rotations`` over the joints' world
    orientations, taken back to local rotations; contacts and scales kept. World orientations, because
    a parent's half-turn twist undone by its child's rotation between two frames moves no joint, and
    smoothing the two local rotations apart broke that (a 0.71 m one-frame jump in a dance).
    Batch-first Motion in, same out."""
    if passes <= 0:
        return motion
    glob = smooth_rotations(motion.fk()[1], passes)                              # (B, T, J, 3, 3)
    return replace(motion, root_pos=smooth_in_time(motion.root_pos, passes),
                   rot=global_to_local(glob).to(motion.rot.dtype))


def keyframes(T: int, stride: int) -> Tensor:
    """Every ``stride``-th frame of T, and the last: (N,) increasing frame indices."""
    idx = torch.arange(0, T, max(1, stride))
    return idx if int(idx[-1]) == T - 1 else torch.cat([idx, torch.tensor([T - 1])])


def _keyframe_weights(idx: Tensor, T: int) -> tuple[Tensor, Tensor, Tensor]:
    """For every frame of T, the keyframes (indices into ``idx`` (N,)) either side, (T,) long each,
    and the weight (T,) of the later one; frames outside the keyframes take the nearest."""
    t = torch.arange(T)
    lo = (torch.searchsorted(idx, t, right=True) - 1).clamp(0, len(idx) - 1)
    hi = (lo + 1).clamp(max=len(idx) - 1)
    w = ((t - idx[lo]).double() / (idx[hi] - idx[lo]).clamp(min=1).double()).clamp(0, 1)
    return lo, hi, w


def interpolate_frames(x: Tensor, idx: Tensor, T: int) -> Tensor:
    """Values at frames ``idx`` (N,) to every frame of T, linearly. x (B, N, ...) -> (B, T, ...)."""
    lo, hi, w = _keyframe_weights(idx, T)
    w = w.to(x.dtype).reshape(1, T, *([1] * (x.dim() - 2)))
    return x[:, lo] * (1 - w) + x[:, hi] * w


def _rotation_spline(R: Tensor, lo: Tensor, hi: Tensor, w: Tensor, cubic: bool) -> Tensor:
    """Rotations R (B, T, ..., 3, 3) between frames lo and hi (N,) at weights w (N,) of hi, in the
    tangent space of R[lo]: the shortest arc R_lo exp(w log(R_lo^T R_hi)), or with ``cubic`` a
    Catmull-Rom spline through the neighbours' logs there (ends extended linearly), so a constant
    turn stays exact. A twist about a bone stays a twist (a 6D blend of a half-turn twist is a bend).
    -> (B, N, ..., 3, 3)."""
    T = R.shape[1]
    a = R[:, lo]
    rel = lambda k: matrix_to_axis_angle(a.transpose(-1, -2) @ R[:, k])     # noqa: E731  (B, N, ..., 3)
    vb = rel(hi)
    w = w.to(R.dtype).reshape(1, -1, *([1] * (vb.dim() - 2)))
    if not cubic or T < 3:
        return a @ axis_angle_to_matrix(w * vb)
    first, last = (lo == 0).reshape(w.shape), (hi == T - 1).reshape(w.shape)
    v0 = torch.where(first, -vb, rel((lo - 1).clamp(min=0)))                 # log at lo - 1
    v3 = torch.where(last, 2 * vb, rel((hi + 1).clamp(max=T - 1)))           # log at hi + 1
    return a @ axis_angle_to_matrix(_catmull_rom(v0, torch.zeros_like(vb), vb, v3, w))   # R[lo]'s log is 0


def interpolate_rotations(R: Tensor, idx: Tensor, T: int) -> Tensor:
    """Rotations at frames ``idx`` (N,) to every frame of T along the shortest arc between
    neighbouring keyframes. R (B, N, ..., 3, 3) -> (B, T, ..., 3, 3)."""
    lo, hi, w = _keyframe_weights(idx, T)
    return _rotation_spline(R, lo, hi, w, cubic=False)


def same_rate(fps: float, other: float) -> bool:
    """Frame rates within 1 % count as one (29.97 and 30): resampling between them would only blur."""
    return abs(fps - other) <= 0.01 * other


def source_positions(frames: int, src_fps: float, fps: float, count: int | None = None) -> Tensor:
    """Where the frames of a clip at ``fps`` fall among its ``frames`` frames at ``src_fps``: (N,)
    fractional source frame indices (float64, clamped to the last frame), frame 0 on frame 0. N is
    ``count``, else as many as cover the whole clip (the last may lie up to one frame past its end)."""
    n = count if count is not None else int(math.ceil((frames - 1) * fps / src_fps - 1e-6)) + 1
    return (torch.arange(max(1, n), dtype=torch.float64) * (src_fps / fps)).clamp(max=frames - 1)


def bracket(pos: Tensor, frames: int) -> tuple[Tensor, Tensor, Tensor]:
    """Fractional frame positions (N,) -> the frames either side (N,) long and the weight (N,) of the
    later one (float64)."""
    lo = pos.floor().long().clamp(0, frames - 1)
    return lo, (lo + 1).clamp(max=frames - 1), pos - lo


def resample_time(x: Tensor, pos: Tensor, cubic: bool = False) -> Tensor:
    """x (B, T, ...) at fractional frame positions pos (N,) -> (B, N, ...): linearly, or with ``cubic``
    by Catmull-Rom (exact at the frames, smooth across them, linear motion kept exactly: the ends are
    extended linearly), so that upsampled motion has no kink, and no acceleration spike, at every frame."""
    T = x.shape[1]
    lo, hi, w = bracket(pos, T)
    w = w.to(x.dtype).reshape(1, -1, *([1] * (x.dim() - 2)))
    a, b = x[:, lo], x[:, hi]
    if not cubic or T < 3:
        return a * (1 - w) + b * w
    ext = torch.cat([2 * x[:, :1] - x[:, 1:2], x, 2 * x[:, -1:] - x[:, -2:-1]], 1)     # (B, T + 2, ...)
    p0, p3 = ext[:, lo], ext[:, hi + 2]                                                  # x[lo - 1], x[hi + 1]
    return _catmull_rom(p0, a, b, p3, w)


def _catmull_rom(p0: Tensor, p1: Tensor, p2: Tensor, p3: Tensor, w: Tensor) -> Tensor:
    """The Catmull-Rom spline between p1 and p2 through their neighbours p0 and p3, at weight w of p2
    (all broadcast together): exact at p1 and p2, and a line stays a line."""
    return 0.5 * (2 * p1 + (p2 - p0) * w + (2 * p0 - 5 * p1 + 4 * p2 - p3) * w ** 2
                  + (3 * p1 - p0 - 3 * p2 + p3) * w ** 3)


def resample_motion(motion: Motion, fps: float, frames: int | None = None) -> Motion:
    """The same motion at another frame rate (``frames`` frames, else as many as cover it): root
    positions and rotations (on the rotation group, ``_rotation_spline``) by Catmull-Rom, contacts
    linearly. Batch-first Motion in, same out."""
    pos = source_positions(motion.frames, motion.fps, fps, frames)
    lo, hi, w = bracket(pos, motion.frames)
    return replace(motion, root_pos=resample_time(motion.root_pos, pos, cubic=True),
                   rot=_rotation_spline(motion.rot, lo, hi, w, cubic=True),
                   contacts=resample_time(motion.contacts, pos), fps=fps)


def motion_at(motion: Motion, idx: Tensor, fps: float) -> Motion:
    """The frames ``idx`` (N,) of a motion, as a motion at ``fps``."""
    return replace(motion, root_pos=motion.root_pos[:, idx], rot=motion.rot[:, idx],
                   contacts=motion.contacts[:, idx], fps=fps)


def motion_from_keyframes(motion: Motion, idx: Tensor, T: int, fps: float) -> Motion:
    """Inverse of ``motion_at``: a motion known at frames ``idx`` to every frame of T at ``fps``, root
    positions and contacts interpolated linearly, rotations along the shortest arc."""
    return replace(motion, root_pos=interpolate_frames(motion.root_pos, idx, T),
                   rot=interpolate_rotations(motion.rot, idx, T),
                   contacts=interpolate_frames(motion.contacts, idx, T), fps=fps)


def correction_from_keyframes(base: Motion, fitted: Motion, idx: Tensor) -> Motion:
    """``base`` (every frame) changed as ``fitted`` (``base`` at frames ``idx`` (N,), then refined) changed
    it: the keyframes' root offsets and local rotation changes (dR = R_fitted R_base^T, column vectors,
    interpolated along the shortest arc) spread to the frames between, so ``base``'s own motion between
    keyframes is kept; bone scales from ``fitted``. Exact at the keyframes."""
    T = base.frames
    d_root = interpolate_frames(fitted.root_pos - base.root_pos[:, idx], idx, T)          # (B, T, 3)
    d_rot = fitted.rot @ base.rot[:, idx].transpose(-1, -2)                              # (B, N, 22, 3, 3)
    d_rot = interpolate_rotations(d_rot, idx, T)                                         # (B, T, 22, 3, 3)
    return replace(base, root_pos=base.root_pos + d_root, rot=d_rot @ base.rot, scales=fitted.scales)


def root_to_model(x: Tensor) -> Tensor:
    """Features -> the model's space, where the root position is (x/z, y/z, log z): where the pelvis
    is seen and how far away, which the 2D determines almost additively. (..., D) -> (..., D)."""
    root = x[..., ROOT_POS]
    z = root[..., 2:].clamp(min=MIN_DEPTH)
    return torch.cat([root[..., :2] / z, z.log(), x[..., ROOT_POS.stop:]], -1)


def root_from_model(y: Tensor) -> Tensor:
    """Inverse of ``root_to_model``. (..., D) -> (..., D)."""
    z = y[..., 2:3].exp()
    return torch.cat([y[..., :2] * z, z, y[..., ROOT_POS.stop:]], -1)


@dataclass(frozen=True)
class FeatureStats:
    """Per-feature normalisation of the model's space (``root_to_model``). mean, std: (D,)."""
    mean: Tensor
    std: Tensor

    def normalize(self, x: Tensor) -> Tensor:
        """World features (..., D) -> normalised model space (..., D)."""
        return (root_to_model(x) - self.mean.to(x)) / self.std.to(x)

    def denormalize(self, x: Tensor) -> Tensor:
        """Normalised model space (..., D) -> world features (..., D)."""
        return root_from_model(x * self.std.to(x) + self.mean.to(x))

    @classmethod
    def from_data(cls, x: Tensor, min_std: float = 0.02) -> "FeatureStats":
        """x: (N, T, D) world features -> stats over N and T; std floored so rarely-moving features are not blown up."""
        flat = root_to_model(x).reshape(-1, x.shape[-1]).double()
        return cls(flat.mean(0).float(), flat.std(0).clamp(min=min_std).float())

    def state_dict(self) -> dict:
        return {"mean": self.mean, "std": self.std}
