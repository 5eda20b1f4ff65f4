"""BVH motion capture: parse, forward kinematics, and retargeting to the 22-joint skeleton.

BVH conventions used here (stated once):
- Euler channels are applied in the order they appear, intrinsic: "Zrotation Yrotation Xrotation"
  gives ``R = Rz @ Ry @ Rx`` (degrees in the file), column vectors as in ``seqprior.rotations``.
- A joint's local translation is its OFFSET, with any position channel replacing that axis
  (for the usual root with OFFSET 0 this is the same as adding).
- Files are Y up. Lengths are converted to metres by ``unit_scale`` (see ``guess_unit_scale``).

Retargeting is position based: the source skeleton's joints are mapped to ours by a table in
``assets/retarget/`` (chosen by joint names), our 4 bone scales are fitted to the source's bone
lengths, the root is the rigid least-squares placement of our pelvis block, and then, top-down, each
bone is aimed from our joint at the source's child joint, keeping the source joint's twist.
"""
from __future__ import annotations

import json
import math
import re
import sys
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .motion import Motion, resample_time, source_positions
from .rotations import axis_rotation, euler_to_matrix, matrix_to_rot6d, rot6d_to_matrix, rotation_between
from .skeleton import ASSETS, SKELETON, forward_kinematics, global_to_local, scaled_offsets


class BVHError(ValueError):
    """A BVH file that cannot be read, or a clip that cannot be retargeted. One line, names the file."""


@dataclass
class BVHClip:
    """A parsed BVH file. offsets (Jb, 3) and end_sites in file units; motion (F, C) raw channel values
    (degrees for rotations), C = sum of len(channels[j]). reference (C,): the reference (T-pose) frame
    that read_bvh dropped from the start of the file, or None."""
    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    channels: list[list[str]]
    motion: np.ndarray
    frame_time: float
    end_sites: dict[int, np.ndarray] = field(default_factory=dict)
    path: str = ""
    reference: np.ndarray | None = None

    @property
    def frames(self) -> int:
        return self.motion.shape[0]

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time


# ---------------------------------------------------------------------------------------- parsing

_CHANNEL = re.compile(r"^[XYZ](position|rotation)$", re.IGNORECASE)


def _floats(tokens: list[str], where: str) -> np.ndarray:
    try:
        x = np.array(tokens, dtype=np.float64)
    except ValueError:
        bad = next(t for t in tokens if not _is_float(t))
        raise BVHError(f"{where}: bad number {bad!r}") from None
    if not np.isfinite(x).all():
        raise BVHError(f"{where}: non-finite number")
    return x


def _is_float(t: str) -> bool:
    try:
        float(t)
        return True
    except ValueError:
        return False


def _parse_hierarchy(lines: list[str], path: str):
    """HIERARCHY section -> (names, parents, offsets, channels, end_sites, index of the MOTION line)."""
    names, parents, offsets, channels, end_sites = [], [], [], [], {}
    stack: list[tuple[str, int]] = []     # open braces: ("joint", j) or ("end", parent j)
    pending = None                        # the node declared on the last ROOT/JOINT/End Site line
    for i, raw in enumerate(lines):
        for piece in re.split(r"([{}])", raw):
            words = piece.split()
            if not words:
                continue
            key, where = words[0].upper(), f"{path}: line {i + 1}"
            if key == "MOTION":
                if stack:
                    raise BVHError(f"{where}: MOTION inside an open '{{' (unbalanced braces)")
                if not names:
                    raise BVHError(f"{path}: no ROOT joint in the HIERARCHY")
                return names, parents, np.array(offsets).reshape(-1, 3), channels, end_sites, i
            if key == "HIERARCHY":
                continue
            if key in ("ROOT", "JOINT"):
                if (key == "ROOT") != (not stack) or bool(names) != (key == "JOINT") or \
                        (stack and stack[-1][0] == "end"):
                    raise BVHError(f"{where}: {key} in the wrong place (one ROOT, JOINTs inside it)")
                if len(words) < 2:
                    raise BVHError(f"{where}: {key} without a name")
                names.append(" ".join(words[1:]))
                parents.append(stack[-1][1] if stack else -1)
                offsets.append([0.0, 0.0, 0.0])
                channels.append([])
                pending = ("joint", len(names) - 1)
            elif key == "END":
                if not stack or stack[-1][0] == "end":
                    raise BVHError(f"{where}: End Site outside a joint")
                pending = ("end", stack[-1][1])
            elif key == "{":
                if pending is None:
                    raise BVHError(f"{where}: '{{' without a ROOT/JOINT/End Site")
                stack.append(pending)
                pending = None
            elif key == "}":
                if not stack:
                    raise BVHError(f"{where}: unbalanced '}}'")
                stack.pop()
            elif key == "OFFSET":
                if not stack or len(words) != 4:
                    raise BVHError(f"{where}: expected 'OFFSET x y z' inside a joint")
                off = _floats(words[1:], where)
                kind, j = stack[-1]
                if kind == "end":
                    end_sites[j] = off
                else:
                    offsets[j] = list(off)
            elif key == "CHANNELS":
                if not stack or stack[-1][0] == "end":
                    raise BVHError(f"{where}: CHANNELS outside a joint")
                n = int(_floats(words[1:2], where)[0]) if len(words) > 1 else -1
                chans = words[2:]
                if n != len(chans) or not all(_CHANNEL.match(c) for c in chans):
                    raise BVHError(f"{where}: bad CHANNELS line (count {n}, names {chans})")
                channels[stack[-1][1]] = chans
            else:
                raise BVHError(f"{where}: unexpected {words[0]!r} in the HIERARCHY")
    raise BVHError(f"{path}: truncated: no MOTION section")


def _header_value(line: str, key: str, where: str) -> float:
    k, _, v = line.partition(":")
    if k.strip().lower() != key.lower() or not v.strip():
        raise BVHError(f"{where}: expected '{key}: value', got {line.strip()[:40]!r}")
    return float(_floats(v.split()[:1], where)[0])


def _is_reference_frame(motion: np.ndarray, rot_cols: np.ndarray) -> bool:
    """Frame 0 is a hand-made reference pose (the CMU conversions' T-pose frame) when every rotation
    value in it is a whole number of degrees (all zero included) and frame 1's are not: captured data
    never comes out integral, a hand-typed pose always does."""
    if motion.shape[0] < 2 or rot_cols.size == 0:
        return False
    whole = lambda f: bool(np.all(motion[f, rot_cols] == np.round(motion[f, rot_cols])))
    return whole(0) and not whole(1)


def read_bvh(path, skip_first_frame: bool | None = None, max_frames: int | None = None) -> BVHClip:
    """Parse a BVH file. ``skip_first_frame``: drop frame 0 (None: auto, see ``_is_reference_frame``);
    ``max_frames``: keep at most this many frames after that. Raises BVHError."""
    path = str(path)
    try:
        lines = Path(path).read_text(errors="replace").splitlines()
    except OSError as e:
        raise BVHError(f"{path}: cannot read ({e.strerror})") from None
    names, parents, offsets, channels, end_sites, m = _parse_hierarchy(lines, path)
    header = [(i, l) for i, l in enumerate(lines[m + 1:], m + 1) if l.strip()]
    if len(header) < 2:
        raise BVHError(f"{path}: truncated: no 'Frames:' / 'Frame Time:' after MOTION")
    frames = _header_value(header[0][1], "Frames", f"{path}: line {header[0][0] + 1}")
    frame_time = _header_value(header[1][1], "Frame Time", f"{path}: line {header[1][0] + 1}")
    if frames != int(frames) or frames < 1 or frame_time <= 0:
        raise BVHError(f"{path}: bad Frames ({frames}) or Frame Time ({frame_time})")
    data = header[2:]
    if len(data) != frames:
        problem = "truncated" if len(data) < frames else "frame count mismatch"
        raise BVHError(f"{path}: {problem}: 'Frames: {int(frames)}' but {len(data)} frame lines")
    motion, reference = _parse_frames(data, channels, path, skip_first_frame, max_frames)
    return BVHClip(names, parents, offsets, channels, motion, frame_time, end_sites, path, reference)


def _parse_frames(data: list[tuple[int, str]], channels: list[list[str]], path: str,
                  skip_first_frame: bool | None, max_frames: int | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Frame lines [(line index, text)] -> motion (F, C) float64 with max_frames applied, and the
    dropped reference frame (C,) or None."""
    C = sum(len(c) for c in channels)
    rows = data[:max_frames + 1] if max_frames else data  # one spare for a dropped reference frame
    tokens = " ".join(l for _, l in rows).split()
    if len(tokens) != len(rows) * C:
        i, l = next((i, l) for i, l in rows if len(l.split()) != C)
        raise BVHError(f"{path}: line {i + 1}: {len(l.split())} values, expected {C} "
                       f"(truncated or corrupt frame)")
    try:
        motion = _floats(tokens, path).reshape(len(rows), C)
    except BVHError:  # find the offending line for the message
        for i, l in rows:
            _floats(l.split(), f"{path}: line {i + 1}")
        raise
    rot_cols = np.array([k for k, c in enumerate(c for cs in channels for c in cs)
                         if c.lower().endswith("rotation")], dtype=int)
    if skip_first_frame is None:
        skip_first_frame = _is_reference_frame(motion, rot_cols)
    reference = motion[0] if skip_first_frame and len(motion) > 1 else None
    motion = motion[1:] if reference is not None else motion
    return (motion[:max_frames] if max_frames else motion), reference


# ------------------------------------------------------------------------------ forward kinematics

# Known length units (metres per file unit). CMU's ASF unit: 0.056444 m (CMU FAQ).
UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001, "inch": 0.0254, "cmu": 0.056444}
REST_HEIGHT = 1.5  # metres: a plausible joint extent (feet to head end site) of an adult at rest


def _local_transforms(clip: BVHClip, dtype=torch.float64) -> tuple[Tensor, Tensor]:
    """Per-frame local translations (F, Jb, 3) in file units and rotations (F, Jb, 3, 3).
    Joints sharing an Euler order are converted in one batched call."""
    m = torch.as_tensor(clip.motion, dtype=dtype)
    F, Jb = m.shape[0], len(clip.names)
    trans = torch.as_tensor(clip.offsets, dtype=dtype).repeat(F, 1, 1)
    rot = torch.eye(3, dtype=dtype).repeat(F, Jb, 1, 1)
    by_order: dict[str, list[tuple[int, list[int]]]] = {}
    col = 0
    for j, chans in enumerate(clip.channels):
        axes, cols = "", []
        for c, name in enumerate(chans, col):
            if name.lower().endswith("position"):
                trans[:, j, "XYZ".index(name[0].upper())] = m[:, c]
            else:
                axes, cols = axes + name[0].upper(), cols + [c]
        by_order.setdefault(axes, []).append((j, cols))
        col += len(chans)
    for axes, items in by_order.items():
        if not axes:
            continue
        joints = [j for j, _ in items]
        angles = torch.deg2rad(m[:, [cols for _, cols in items]])         # (F, n, len(axes))
        if sorted(axes) == ["X", "Y", "Z"]:
            rot[:, joints] = euler_to_matrix(angles, axes)
        else:  # fewer or repeated axes: compose the same way, one axis at a time
            R = axis_rotation(axes[0], angles[..., 0])
            for k, a in enumerate(axes[1:], 1):
                R = R @ axis_rotation(a, angles[..., k])
            rot[:, joints] = R
    return trans, rot


def rest_height(clip: BVHClip) -> float:
    """Vertical extent of the zero-pose skeleton, joints and End Sites, in file units."""
    off = torch.as_tensor(clip.offsets, dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64).expand(len(clip.names), 3, 3)
    pos = forward_kinematics(torch.zeros(3, dtype=torch.float64), eye, off, tuple(clip.parents))[0]
    ys = torch.cat([pos[:, 1]] + [pos[j, 1:2] + float(e[1]) for j, e in clip.end_sites.items()])
    return float(ys.max() - ys.min())


def guess_unit_scale(clip: BVHClip) -> float:
    """Metres per file unit. Rule: of the known units (``UNITS``: m, cm, mm, inch, CMU), the one that
    makes the zero-pose skeleton's height closest (in log ratio) to ``REST_HEIGHT`` (1.5 m)."""
    h = rest_height(clip)
    if h <= 0:
        raise BVHError(f"{clip.path}: the skeleton has no height, cannot guess its units")
    return min(UNITS.values(), key=lambda u: abs(math.log(h * u / REST_HEIGHT)))


def bvh_forward_kinematics(clip: BVHClip, unit_scale: float | None = None) -> tuple[Tensor, Tensor]:
    """World joint positions (F, Jb, 3) in metres and global rotations (F, Jb, 3, 3), float64, Y up.
    ``unit_scale``: metres per file unit (None: ``guess_unit_scale``)."""
    scale = guess_unit_scale(clip) if unit_scale is None else unit_scale
    trans, rot = _local_transforms(clip)
    pos, glob = forward_kinematics(trans[:, 0], rot, trans, tuple(clip.parents))
    return pos * scale, glob


def bvh_joint_positions(clip: BVHClip, unit_scale: float | None = None) -> Tensor:
    """(F, Jb, 3) world joint positions in metres."""
    return bvh_forward_kinematics(clip, unit_scale)[0]


# ----------------------------------------------------------------------------------- retargeting

LIMB_JOINTS = tuple(SKELETON.index(f"{s}_{n}") for n in ("hip", "knee", "ankle", "shoulder", "elbow", "wrist")
                    for s in ("left", "right"))
# m above a joint's flat-foot height. Our foot joint sits 5.5 cm under the ankle, CMU's 2 cm, so a
# flat source foot leaves our foot joint a few cm up: 5 cm missed most of a walk's stance.
CONTACT_HEIGHT = 0.08
CONTACT_SPEED = 0.3     # m/s (central differences at 30 fps blur a planted foot's speed)
CONTACT_SMOOTH = 3      # frames, majority vote (5 would erase running contacts)


@dataclass(frozen=True)
class RetargetTable:
    """Per target joint: the source joints and weights of its position, and the source joint whose
    global rotation gives its twist."""
    name: str
    mix: tuple[tuple[tuple[str, float], ...], ...]
    rotation: tuple[str, ...]


def _norm_name(name: str) -> str:
    return name.split(":")[-1].strip().lower()


def load_retarget_table(path) -> RetargetTable:
    """Read a table like ``assets/retarget/cmu.json`` (see its description)."""
    joints = json.loads(Path(path).read_text())["joints"]
    missing = set(SKELETON.names) - set(joints)
    if missing:
        raise BVHError(f"{path}: retarget table lacks joints {sorted(missing)}")
    mix, rotation = [], []
    for name in SKELETON.names:
        spec = joints[name]
        spec = {"mix": {spec: 1.0}, "rotation": spec} if isinstance(spec, str) else spec
        total = sum(spec["mix"].values())
        mix.append(tuple((src, w / total) for src, w in spec["mix"].items()))
        rotation.append(spec["rotation"])
    return RetargetTable(Path(path).stem, tuple(mix), tuple(rotation))


def find_retarget_table(names: list[str], folder=None) -> RetargetTable:
    """The first table in ``assets/retarget/`` (sorted) whose source joints all exist in ``names``."""
    have = {_norm_name(n) for n in names}
    for path in sorted(Path(folder or ASSETS / "retarget").glob("*.json")):
        table = load_retarget_table(path)
        needed = {_norm_name(s) for m in table.mix for s, _ in m} | {_norm_name(s) for s in table.rotation}
        if needed <= have:
            return table
    raise BVHError(f"no retarget table in {folder or ASSETS / 'retarget'} matches joints {names[:6]}...")


def _table_indices(table: RetargetTable, names: list[str]) -> tuple[Tensor, list[int]]:
    """Mixing matrix W (22, Jb) (target = W @ source positions) and rotation source indices (22,)."""
    index = {_norm_name(n): j for j, n in enumerate(names)}
    W = torch.zeros(len(table.mix), len(names), dtype=torch.float64)
    for k, pairs in enumerate(table.mix):
        for src, w in pairs:
            W[k, index[_norm_name(src)]] += w
    return W, [index[_norm_name(s)] for s in table.rotation]


def resample(x: Tensor, src_fps: float, fps: float) -> Tensor:
    """Linear resampling along dim 0: (F, ...) at src_fps -> (T, ...) at fps, same start time."""
    F = x.shape[0]
    T = int(math.floor((F - 1) * fps / src_fps + 1e-6)) + 1                  # no frame past the end
    return resample_time(x[None], source_positions(F, src_fps, fps, T))[0]


def resample_rotations(R: Tensor, src_fps: float, fps: float) -> Tensor:
    """(F, ..., 3, 3) -> (T, ..., 3, 3): lerp of the 6D representation, re-orthonormalised
    (close to slerp for neighbouring frames)."""
    return rot6d_to_matrix(resample(matrix_to_rot6d(R), src_fps, fps))


def fit_scales(target: Tensor) -> Tensor:
    """Least-squares bone scales (4,) = (overall, torso, arms, legs) from target joints (T, 22, 3).
    overall: the single best uniform scale of our rest bone lengths to the source's mean lengths;
    each group: the best multiplier of overall for its bones (exact LS of the product per group)."""
    parents = torch.tensor(SKELETON.parents[1:])
    L = (target[:, 1:] - target[:, parents]).norm(dim=-1).mean(0)                # (21,) mean lengths
    ours = SKELETON.offsets_tensor(torch.float64)[1:].norm(dim=-1)                # (21,)
    group = torch.tensor(SKELETON.joint_group[1:])
    overall = (ours * L).sum() / (ours * ours).sum()
    scales = torch.ones(len(SKELETON.scale_groups), dtype=torch.float64)
    for g in range(1, len(scales)):
        sel = group == g
        if sel.any():
            scales[g] = (ours[sel] * L[sel]).sum() / (overall * (ours[sel] ** 2).sum())
    scales[0] = overall
    return scales


def _kabsch(P: Tensor, Q: Tensor) -> Tensor:
    """Rotation R (T, 3, 3) minimising sum_i |R @ P_i - Q_i|^2 for points P (N, 3), Q (T, N, 3)."""
    H = torch.einsum("na,tnb->tab", P, Q)                                      # (T, 3, 3)
    U, _, Vh = torch.linalg.svd(H)
    d = torch.det(Vh.transpose(-1, -2) @ U.transpose(-1, -2)).sign()
    D = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    return Vh.transpose(-1, -2) @ D @ U.transpose(-1, -2)


def fit_root(target: Tensor, offsets: Tensor) -> tuple[Tensor, Tensor]:
    """Root orientation (T, 3, 3) and position (T, 3): the rigid placement of our pelvis block (the
    pelvis and its children, rest ``offsets`` (22, 3)) closest in least squares to the target joints
    (T, 22, 3). Skeletons disagree on where hips sit relative to the spine (CMU's are 5 cm in front of
    it, ours under it), so pinning the root on the source pelvis puts all of that error on the legs."""
    block = [0] + [k for k, p in enumerate(SKELETON.parents) if p == 0]
    P, Q = offsets[block].clone(), target[:, block]
    P[0] = 0
    Pc, Qc = P.mean(0), Q.mean(1)
    R = _kabsch(P - Pc, Q - Qc[:, None])
    return R, Qc - torch.einsum("tab,b->ta", R, Pc)


def solve_rotations(target: Tensor, root_rot: Tensor | None, root: Tensor, src_rot: Tensor,
                    offsets: Tensor) -> tuple[Tensor, Tensor]:
    """Global rotations (T, 22, 3, 3) and the joint positions (T, 22, 3) they give, solved top-down from
    the root pose (root_rot (T, 3, 3), root (T, 3)) so each of our bones (rest ``offsets`` (22, 3))
    points from our joint to the target child joint (target (T, 22, 3)): aiming from where our joint
    is, not along the source bone, stops position errors adding up down a chain. One child: the
    smallest correction of the source joint's global rotation ``src_rot`` (T, 22, 3, 3) that aims the
    bone (keeps its twist). Several children: the best rotation of all child bones (Kabsch).
    No child: src_rot. ``root_rot`` None: the root is aimed like any joint (Kabsch of hips and spine)."""
    glob, pos = list(src_rot.unbind(1)), [root] + [None] * (len(SKELETON.names) - 1)
    if root_rot is not None:
        glob[0] = root_rot
    for j in range(len(SKELETON.names)):
        kids = [k for k, p in enumerate(SKELETON.parents) if p == j]
        if j == 0 and root_rot is not None:
            pass                                                             # the given root rotation
        elif len(kids) == 1:
            k = kids[0]
            aim = torch.einsum("tab,b->ta", src_rot[:, j], offsets[k])
            glob[j] = rotation_between(aim, target[:, k] - pos[j]) @ src_rot[:, j]
        elif len(kids) > 1:
            glob[j] = _kabsch(offsets[kids], target[:, kids] - pos[j][:, None])
        for k in kids:
            pos[k] = pos[j] + torch.einsum("tab,b->ta", glob[j], offsets[k])
    return torch.stack(glob, 1), torch.stack(pos, 1)


def reaimed_rotations(pos: Tensor, glob: Tensor, scales: Tensor) -> Tensor:
    """Local rotations (B, T, 22, 3, 3) whose FK puts the bones of ``scales`` (B, 4) through the joints
    ``pos`` (B, T, 22, 3): the global rotations ``glob`` (B, T, 22, 3, 3) each turned the least way
    that aims its bone (``solve_rotations``, twists kept; the root by its hips and spine)."""
    rot = [global_to_local(solve_rotations(pos[i].double(), None, pos[i, :, 0].double(), glob[i].double(),
                                           scaled_offsets(scales[i].double()))[0]) for i in range(pos.shape[0])]
    return torch.stack(rot).to(glob.dtype)


def flat_foot_heights(scales: Tensor) -> Tensor:
    """Height above the ground of each contact joint when the feet are flat, (..., 4) for scales (..., 4):
    the lowest contact joint sits at ``sole_height``, the others at their rest height above it."""
    y = rest_joint_heights(scales)[..., list(SKELETON.contact_joints)]
    return y - y.min(-1, keepdim=True).values + SKELETON.sole_height


def rest_joint_heights(scales: Tensor) -> Tensor:
    """Rest-pose (T-pose) joint heights relative to the pelvis, (..., 22)."""
    off = scaled_offsets(scales)
    y = [off[..., 0, 1]]
    for j in range(1, len(SKELETON.names)):  # T-pose: every global rotation is the identity
        y.append(y[SKELETON.parents[j]] + off[..., j, 1])
    return torch.stack(y, -1)


def foot_contacts(feet: Tensor, flat: Tensor, fps: float) -> Tensor:
    """Contact labels (T, 4) in {0, 1} for contact joint positions (T, 4, 3) with the ground at y = 0:
    within CONTACT_HEIGHT of the joint's flat-foot height ``flat`` (4,) and slower than CONTACT_SPEED,
    then a majority vote over CONTACT_SMOOTH frames (removes one-frame flickers)."""
    speed = torch.gradient(feet, spacing=1.0 / fps, dim=0)[0].norm(dim=-1) if len(feet) > 1 \
        else torch.zeros(feet.shape[:2], dtype=feet.dtype)
    raw = ((feet[..., 1] - flat < CONTACT_HEIGHT) & (speed < CONTACT_SPEED)).to(feet.dtype)   # (T, 4)
    pad = CONTACT_SMOOTH // 2
    x = torch.nn.functional.pad(raw.T[None], (pad, pad), mode="replicate")
    return (torch.nn.functional.avg_pool1d(x, CONTACT_SMOOTH, stride=1)[0].T > 0.5).to(feet.dtype)


def rest_rotations(clip: BVHClip) -> Tensor:
    """Source global rotations (Jb, 3, 3) in the pose that stands for our rest (T-) pose: the file's
    reference frame when read_bvh dropped one (CMU's T-pose frame, legs and neck adjusted from the
    zero pose), else the zero pose (identities). Source rotations are taken relative to these, so a
    source T-pose gives our rest rotations."""
    if clip.reference is None:
        return torch.eye(3, dtype=torch.float64).repeat(len(clip.names), 1, 1)
    return bvh_forward_kinematics(replace(clip, motion=clip.reference[None]), 1.0)[1][0]


def retarget(clip: BVHClip, fps: float = 30.0, table: RetargetTable | None = None,
             unit_scale: float | None = None) -> tuple[Motion, dict]:
    """Retarget a BVH clip to our skeleton at ``fps``. Returns a Motion (batch 1, float32) and info:
    source_positions (T, Jb, 3), source_rotations (T, Jb, 3, 3) (global) and source_names,
    target_positions (T, 22, 3) (the table applied), retargeted (T, 22, 3) (our FK, float64), scales
    (4,), unit_scale, table (its name), ground (the source height moved to y = 0), joint_error (22,)
    mean metres, error_{limbs,all}_{mean,max} metres.
    Ground rule: over the clip, the lowest contact joint, relative to its flat-foot height
    (``flat_foot_heights``), touches y = 0; so no foot joint ever goes below its sole height."""
    table = table or find_retarget_table(clip.names)
    W, rot_src = _table_indices(table, clip.names)
    unit = guess_unit_scale(clip) if unit_scale is None else unit_scale
    src_pos, src_glob = bvh_forward_kinematics(clip, unit)
    src_pos = resample(src_pos, clip.fps, fps)                                  # (T, Jb, 3)
    src_rot = resample_rotations(src_glob[:, rot_src] @ rest_rotations(clip)[rot_src].transpose(-1, -2),
                                 clip.fps, fps)                                # (T, 22, 3, 3)
    target = torch.einsum("kj,tjc->tkc", W, src_pos)                           # (T, 22, 3)
    scales = fit_scales(target)
    offsets = scaled_offsets(scales)
    root_rot, root = fit_root(target, offsets)
    glob, pos = solve_rotations(target, root_rot, root, src_rot, offsets)
    flat = flat_foot_heights(scales)
    feet = list(SKELETON.contact_joints)
    ground = float((pos[:, feet, 1] - flat).min())
    up = torch.tensor([0.0, ground, 0.0], dtype=torch.float64)
    root, pos, target, src_pos = root - up, pos - up, target - up, src_pos - up
    contacts = foot_contacts(pos[:, feet], flat, fps)
    motion = Motion(root.float(), global_to_local(glob).float(), contacts.float(), scales.float(), fps)
    err = (pos - target).norm(dim=-1)                                           # (T, 22)
    limbs = err[:, list(LIMB_JOINTS)]
    info = dict(source_positions=src_pos, source_names=list(clip.names), target_positions=target,
                source_rotations=resample_rotations(src_glob, clip.fps, fps),
                retargeted=pos, scales=scales, unit_scale=unit, ground=ground, table=table.name,
                joint_error=err.mean(0), error_limbs_mean=float(limbs.mean()), error_limbs_max=float(limbs.max()),
                error_all_mean=float(err.mean()), error_all_max=float(err.max()))
    return motion, info


def load_bvh_dir(folder, fps: float = 30.0, max_frames: int | None = None) -> list[Motion]:
    """Every .bvh below ``folder`` (recursive, sorted), retargeted. Files that fail are skipped with a
    warning; raises BVHError when there is no .bvh file or none loads."""
    paths = sorted(Path(folder).rglob("*.bvh"))
    if not paths:
        raise BVHError(f"{folder}: no .bvh files found (searched recursively)")
    motions = []
    for path in paths:
        try:
            motions.append(retarget(read_bvh(path, max_frames=max_frames), fps)[0])
        except BVHError as e:
            warnings.warn(f"skipping {e}")
    if not motions:
        raise BVHError(f"{folder}: none of the {len(paths)} .bvh files could be loaded")
    return motions


def retarget_report(folder, fps: float = 30.0, max_frames: int | None = None) -> dict:
    """Retarget every .bvh below ``folder`` and print per-clip and overall errors (mm) over the 12 limb
    joints and all 22 joints, and the load + retarget time. Returns the overall numbers."""
    paths = sorted(Path(folder).rglob("*.bvh"))
    if not paths:
        raise BVHError(f"{folder}: no .bvh files below it")
    start, rows, errs = time.perf_counter(), [], []
    for path in paths:
        _, info = retarget(read_bvh(path, max_frames=max_frames), fps)
        err = (info["retargeted"] - info["target_positions"]).norm(dim=-1)
        errs.append(err)
        rows.append((path.name, err.shape[0], info))
    seconds = time.perf_counter() - start
    print(f"{'clip':12s} {'frames':>6s} {'limb mean':>9s} {'limb max':>8s} {'all mean':>8s} {'all max':>7s}  scales")
    for name, T, info in rows:
        print(f"{name:12s} {T:6d} {info['error_limbs_mean'] * 1e3:9.1f} {info['error_limbs_max'] * 1e3:8.1f} "
              f"{info['error_all_mean'] * 1e3:8.1f} {info['error_all_max'] * 1e3:7.1f}  "
              + " ".join(f"{s:.3f}" for s in info["scales"].tolist()))
    err = torch.cat(errs)
    limbs = err[:, list(LIMB_JOINTS)]
    total = dict(clips=len(rows), frames=err.shape[0], seconds=seconds,
                 limbs_mean_mm=float(limbs.mean()) * 1e3, limbs_max_mm=float(limbs.max()) * 1e3,
                 all_mean_mm=float(err.mean()) * 1e3, all_max_mm=float(err.max()) * 1e3,
                 per_joint_mm={n: float(e) * 1e3 for n, e in zip(SKELETON.names, err.mean(0))})
    print(f"ALL {total['clips']} clips, {total['frames']} frames at {fps} fps: limbs mean "
          f"{total['limbs_mean_mm']:.1f} mm, max {total['limbs_max_mm']:.1f} mm; all 22 joints mean "
          f"{total['all_mean_mm']:.1f} mm, max {total['all_max_mm']:.1f} mm; load + retarget {seconds:.1f} s")
    print("per joint mean (mm): " + ", ".join(f"{n} {e:.0f}" for n, e in total["per_joint_mm"].items()))
    return total


if __name__ == "__main__":  # python -m seqprior.bvh FOLDER
    try:
        retarget_report(sys.argv[1] if len(sys.argv) > 1 else ".")
    except BVHError as e:
        sys.exit(f"python -m seqprior.bvh: error: {e}")
