"""The 22-joint skeleton (SMPL topology, Y up, metres), per-clip bone scales and forward kinematics.

Rotations follow ``seqprior.rotations``: column vectors, ``v_parent = R_local @ v_child``.
FK: ``G[0] = R[0]``, ``G[j] = G[parent] @ R[j]``; ``p[0] = root``, ``p[j] = p[parent] + G[parent] @ offset[j]``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import torch
from torch import Tensor

ASSETS = Path(__file__).resolve().parent.parent / "assets"
if not (ASSETS / "skeleton.json").exists():  # installed non-editable: assets are package data
    ASSETS = Path(__file__).resolve().parent / "assets"


class NamedOffsets:
    """A table of names, each with an offset in metres (``names``, ``offsets`` fields of the dataclass
    it is mixed into): a skeleton's bones, a keypoint format's markers."""
    names: tuple[str, ...]
    offsets: tuple[tuple[float, float, float], ...]

    def index(self, name: str) -> int:
        return self.names.index(name)

    def offsets_tensor(self, dtype=torch.float32, device=None) -> Tensor:
        """(N, 3) offsets."""
        return torch.tensor(self.offsets, dtype=dtype, device=device)


@dataclass(frozen=True)
class SkeletonDef(NamedOffsets):
    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: tuple[tuple[float, float, float], ...]
    scale_groups: tuple[str, ...]          # the group names: overall, torso, arms, legs
    joint_group: tuple[int, ...]           # per joint: index into scale_groups of its bone
    contact_joints: tuple[int, ...]
    mirror: tuple[int, ...]                # per joint: its left/right mirror joint
    sole_height: float                     # foot joint height above the ground when flat
    head_top: float                        # head joint to the top of the head

    @property
    def num_joints(self) -> int:
        return len(self.names)


@lru_cache(maxsize=None)
def load_skeleton(path: str | None = None) -> SkeletonDef:
    """Read ``assets/skeleton.json`` (or ``path``)."""
    data = json.loads(Path(path or ASSETS / "skeleton.json").read_text())
    joints = data["joints"]
    names = tuple(j["name"] for j in joints)
    groups = tuple(data["scale_groups"])
    mirror = list(range(len(names)))
    for a, b in data["mirror_pairs"]:
        ia, ib = names.index(a), names.index(b)
        mirror[ia], mirror[ib] = ib, ia
    return SkeletonDef(
        names=names,
        parents=tuple(j["parent"] for j in joints),
        offsets=tuple(tuple(j["offset"]) for j in joints),
        scale_groups=groups,
        joint_group=tuple(groups.index(j["scale_group"]) for j in joints),
        contact_joints=tuple(names.index(n) for n in data["contact_joints"]),
        mirror=tuple(mirror),
        sole_height=float(data["sole_height"]),
        head_top=float(data["head_top"]),
    )


SKELETON = load_skeleton()
JOINT_NAMES = SKELETON.names
PARENTS = SKELETON.parents
NUM_JOINTS = SKELETON.num_joints
NUM_SCALES = len(SKELETON.scale_groups)

# the joints whose rotations place a limb (a leg's from the hip down, an arm's from the shoulder down)
LIMB_CHAINS: dict[str, tuple[str, ...]] = {
    **{f"{s}_leg": (f"{s}_hip", f"{s}_knee", f"{s}_ankle", f"{s}_foot") for s in ("left", "right")},
    **{f"{s}_arm": (f"{s}_shoulder", f"{s}_elbow", f"{s}_wrist") for s in ("left", "right")},
}
LIMB_CHAINS["legs"] = LIMB_CHAINS["left_leg"] + LIMB_CHAINS["right_leg"]
LIMB_CHAINS["arms"] = LIMB_CHAINS["left_arm"] + LIMB_CHAINS["right_arm"]


def scaled_offsets(scales: Tensor | None, skel: SkeletonDef = SKELETON, dtype=None, device=None) -> Tensor:
    """Bone offsets for per-clip bone-length scales.

    scales: (..., 4) = (overall, torso, arms, legs) multipliers, or None for the rest skeleton.
    Returns (..., J, 3): ``offset[j] * overall * group_scale[group(j)]``.
    """
    if scales is None:
        return skel.offsets_tensor(dtype or torch.float32, device)
    base = skel.offsets_tensor(scales.dtype, scales.device)                    # (J, 3)
    group = torch.tensor(skel.joint_group, device=scales.device)              # (J,)
    per_joint = scales[..., :1] * scales[..., group]                          # (..., J)
    return base * per_joint[..., None]


def forward_kinematics(root_pos: Tensor, local_rot: Tensor, offsets: Tensor,
                       parents: tuple[int, ...] = PARENTS) -> tuple[Tensor, Tensor]:
    """Batched differentiable FK.

    root_pos: (..., 3) pelvis position; local_rot: (..., J, 3, 3) with local_rot[..., 0] the root
    orientation; offsets: (J, 3) or broadcastable (..., J, 3) bone offsets (see ``scaled_offsets``).
    Returns joint positions (..., J, 3) and global rotations (..., J, 3, 3).
    """
    J = local_rot.shape[-3]
    batch = local_rot.shape[:-3]
    # joints first, frames last: each 3x3 product is then 27 multiply-adds over long rows, faster on
    # CPU (forward and backward) than batched matmuls of tiny matrices; unbind once rather than index
    # per joint (indexing's backward writes a full-size zero gradient for every joint)
    rots = local_rot.reshape(-1, J, 3, 3).permute(1, 2, 3, 0).contiguous().unbind(0)   # J x (3, 3, N)
    offs = offsets.expand(*batch, J, 3).reshape(-1, J, 3).permute(1, 2, 0).contiguous().unbind(0)  # J x (3, N)
    glob: list[Tensor] = [rots[0]]
    pos: list[Tensor] = [root_pos.expand(*batch, 3).reshape(-1, 3).T]
    for j in range(1, J):
        p = parents[j]
        pos.append(pos[p] + (glob[p] * offs[j][None]).sum(1))                # p + G o
        glob.append((glob[p][:, :, None] * rots[j][None]).sum(1))            # G R
    return (torch.stack(pos).permute(2, 0, 1).reshape(*batch, J, 3),
            torch.stack(glob).permute(3, 0, 1, 2).reshape(*batch, J, 3, 3))


def rest_joints(scales: Tensor | None = None) -> Tensor:
    """Rest-pose (T-pose) joint positions with the pelvis at the origin. (..., J, 3)."""
    off = scaled_offsets(scales)
    eye = torch.eye(3, dtype=off.dtype, device=off.device).expand(*off.shape[:-1], 3, 3)
    pos, _ = forward_kinematics(torch.zeros_like(off[..., 0, :]), eye, off)
    return pos


def global_to_local(glob: Tensor, parents: tuple[int, ...] = PARENTS) -> Tensor:
    """Inverse of the rotation half of FK. (..., J, 3, 3) global -> (..., J, 3, 3) local."""
    local = [glob[..., 0, :, :]]
    for j in range(1, glob.shape[-3]):
        local.append(glob[..., parents[j], :, :].transpose(-1, -2) @ glob[..., j, :, :])
    return torch.stack(local, dim=-3)


def mirror_rotations(local_rot: Tensor, skel: SkeletonDef = SKELETON) -> Tensor:
    """Mirror across the YZ plane (x -> -x): swap left/right joints, conjugate by diag(-1, 1, 1).
    (..., J, 3, 3) -> (..., J, 3, 3). Exact only for a left/right symmetric rest skeleton."""
    M = torch.diag(torch.tensor([-1.0, 1.0, 1.0], dtype=local_rot.dtype, device=local_rot.device))
    return M @ local_rot[..., list(skel.mirror), :, :] @ M
