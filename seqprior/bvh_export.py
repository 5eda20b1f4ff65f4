"""BVH export: one person of a Motion as a BVH file of our 22 joints, for mocap and animation tools.

Centimetres, Y up, the motion's own world frame (a reconstruction's: ground at y = 0), ``Frame Time``
1 / fps. Joints carry our names (``skeleton.JOINT_NAMES``) and the person's scaled rest bones as
OFFSETs; the root has ``Xposition Yposition Zposition Zrotation Xrotation Yrotation`` channels, the
others ``Zrotation Xrotation Yrotation``, in degrees: ``R = Rz @ Rx @ Ry``, the convention
``seqprior.bvh`` reads (column vectors, see ``seqprior.rotations``). Our rest pose is a T-pose with
identity rotations, so each joint's channels are its local rotation itself. The leaves (head, wrists,
feet) end in an End Site: the top of the head, and a stub along the wrist's and foot's own bone.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import torch

from .files import atomic_write
from .motion import Motion
from .rotations import continuous_euler, matrix_to_euler
from .skeleton import JOINT_NAMES, PARENTS, SKELETON, scaled_offsets

CM_PER_M = 100.0
ORDER = "ZXY"
CHANNELS = " ".join(f"{a}rotation" for a in ORDER)
LEAF_STUB = 0.4          # an End Site past a wrist or foot: this fraction of the leaf's own bone


def _children(j: int) -> list[int]:
    return [c for c, p in enumerate(PARENTS) if p == j]


def hierarchy_order() -> list[int]:
    """Our joints in the order a BVH hierarchy lists them (depth first from the pelvis): the order of
    the MOTION section's channels."""
    out, stack = [], [0]
    while stack:
        j = stack.pop()
        out.append(j)
        stack.extend(reversed(_children(j)))
    return out


def _hierarchy(j: int, offsets: np.ndarray, head_top: float, depth: int = 0) -> list[str]:
    """The HIERARCHY lines of joint j and its subtree. offsets (J, 3) in cm."""
    pad = "\t" * depth
    if j == 0:
        lines = [f"ROOT {JOINT_NAMES[0]}", "{", "\tOFFSET 0.0 0.0 0.0",
                 f"\tCHANNELS 6 Xposition Yposition Zposition {CHANNELS}"]
    else:
        o = offsets[j]
        lines = [f"{pad}JOINT {JOINT_NAMES[j]}", pad + "{", f"{pad}\tOFFSET {o[0]:.5f} {o[1]:.5f} {o[2]:.5f}",
                 f"{pad}\tCHANNELS 3 {CHANNELS}"]
    kids = _children(j)
    for c in kids:
        lines += _hierarchy(c, offsets, head_top, depth + 1)
    if not kids:
        end = (0.0, head_top, 0.0) if j == SKELETON.index("head") else LEAF_STUB * offsets[j]
        lines += [f"{pad}\tEnd Site", pad + "\t{", f"{pad}\t\tOFFSET {end[0]:.5f} {end[1]:.5f} {end[2]:.5f}",
                  pad + "\t}"]
    return lines + [pad + "}"]


def bvh_text(motion: Motion, b: int = 0) -> str:
    """Person ``b`` of ``motion`` (B, T) as the text of a BVH file."""
    m = motion.detach()
    T = m.frames
    offsets = scaled_offsets(m.scales.double())[b].cpu().numpy() * CM_PER_M            # (J, 3)
    head = SKELETON.index("head")
    head_top = SKELETON.head_top * float(m.scales[b, 0] * m.scales[b, SKELETON.joint_group[head]]) * CM_PER_M
    order = hierarchy_order()
    # continuous in time: no channel jumps by a turn (importers' curves would spin the joint)
    angles = torch.rad2deg(continuous_euler(matrix_to_euler(m.rot[b].double().cpu(), ORDER)))[:, order]  # (T, J, 3)
    rows = np.concatenate([m.root_pos[b].double().cpu().numpy() * CM_PER_M, angles.reshape(T, -1).numpy()], 1)
    lines = ["HIERARCHY", *_hierarchy(0, offsets, head_top), "MOTION", f"Frames: {T}",
             f"Frame Time: {1.0 / m.fps:.10f}"]
    lines += [" ".join(f"{v:.5f}" for v in row) for row in rows]
    return "\n".join(lines) + "\n"


def bvh_paths(path, persons: int) -> list[Path]:
    """Where ``persons`` people go for an output named ``path``: the path itself for one, else
    ``NAME_0.bvh``, ``NAME_1.bvh``, ... beside it (a BVH file holds one skeleton)."""
    path = Path(path)
    if persons == 1:
        return [path]
    width = max(1, int(math.log10(persons - 1)) + 1)
    return [path.with_name(f"{path.stem}_{p:0{width}d}{path.suffix}") for p in range(persons)]


class BVHExportError(ValueError):
    """A motion or path that cannot be written as BVH; one line."""


def write_bvh(path, motion: Motion) -> list[Path]:
    """Every person's BVH (``bvh_paths``), each written atomically; on a failure none of this call's
    files is left behind. Returns the files. Raises BVHExportError for an empty motion, a frame rate
    that is not positive or a missing folder."""
    path = Path(path)
    if motion.frames < 1 or not motion.fps > 0:
        raise BVHExportError(f"BVH export: need at least one frame and fps > 0, got T={motion.frames}, "
                             f"fps={motion.fps}")
    if not path.parent.is_dir():
        raise BVHExportError(f"{path}: output folder {path.parent} does not exist")
    paths, done = bvh_paths(path, motion.batch), []
    try:
        for b, p in enumerate(paths):
            atomic_write(p, lambda tmp, b=b: tmp.write_text(bvh_text(motion, b)))
            done.append(p)
    except BaseException:
        for p in done:
            p.unlink(missing_ok=True)
        raise
    return paths
