"""USD export of motions (UsdSkel) and read-back, as the DESIGN.md USD contract says.

Per person b: ``/World/Person_b`` (SkelRoot) with ``Skeleton`` (joint paths ``pelvis/left_hip/...``),
``Animation`` (translations, rotations, scales at every time code) and ``Body``, a box-per-bone mesh
rigidly skinned to the skeleton. Optional ``/World/Camera``. Stage: metres, Y up, time codes 0 .. T-1.

Convention: our matrices act on column vectors (``v' = R @ v``); USD composes row vectors
(``v' = v * M``), so a USD matrix is the transpose of ours, with the translation in the last row.
``usd_matrix`` is the one place this conversion happens.

Joint frames: our joints' frames are the world's in the rest pose; a USD joint's frame is turned by
``bone_frames`` so that its y axis runs along its bone to its child, the way a DCC (Blender) draws a
bone, else every bone points up. Rotations and translations are authored in those frames; the joints'
world positions and the skinned mesh are the same either way.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdSkel, Vt

from .camera import Camera
from .files import atomic_write
from .motion import Motion
from .rotations import continuous_quaternions, matrix_to_quaternion
from .skeleton import PARENTS, SKELETON, rest_joints, scaled_offsets

USD_EXTENSIONS = (".usda", ".usdc", ".usd")
BONE_WIDTH = 0.06           # metres: box cross-section of the body mesh
SENSOR_WIDTH_MM = 36.0      # full-frame horizontal aperture; focal length in mm follows from it
LENS_UNIT_MM = 100.0        # USD's lens and filmback values are in tenths of a scene unit: 100 mm on
                            # this metre stage (a 28 mm lens is authored 0.28; 28 read as 2.8 m)


class USDExportError(ValueError):
    pass


def usd_matrix(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Our column-vector rigid transform (R (..., 3, 3), t (..., 3)) -> USD row-vector 4x4 (..., 4, 4):
    ``[[R^T, 0], [t, 1]]``, so that ``[v, 1] @ M = [R @ v + t, 1]``."""
    M = np.zeros((*R.shape[:-2], 4, 4))
    M[..., :3, :3] = np.swapaxes(R, -1, -2)
    M[..., 3, :3] = t
    M[..., 3, 3] = 1.0
    return M


def joint_paths(names=SKELETON.names, parents=PARENTS) -> list[str]:
    """UsdSkel joint paths: each joint's ancestors' names joined by '/', e.g. 'pelvis/left_hip/left_knee'."""
    paths: list[str] = []
    for name, p in zip(names, parents):
        paths.append(name if p < 0 else f"{paths[p]}/{name}")
    return paths


def build_stage(motion: Motion, camera: Camera | None = None, names: list[str] | None = None,
                stage: Usd.Stage | None = None, present=None) -> Usd.Stage:
    """Author the whole scene on ``stage`` (a new in-memory stage by default) and return it.
    present (B, T) bool or None: a person is invisible where False (before a track's first detection
    and after its last: the motion there only holds its pose)."""
    B, T = motion.batch, motion.frames
    names = names or [f"Person_{b}" for b in range(B)]
    if len(set(names)) != B or not all(Sdf.Path.IsValidIdentifier(n) for n in names) or "Camera" in names:
        raise USDExportError(f"USD export: need {B} distinct valid prim names, got {names}")
    if T < 1 or not motion.fps > 0:
        raise USDExportError(f"USD export: need at least one frame and fps > 0, got T={T}, fps={motion.fps}")
    stage = stage or Usd.Stage.CreateInMemory()
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    stage.SetTimeCodesPerSecond(motion.fps)
    stage.SetFramesPerSecond(motion.fps)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(T - 1)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    m = motion.detach()
    rot = m.rot.double().cpu().numpy()                                         # (B, T, J, 3, 3)
    offsets = scaled_offsets(m.scales.double()).cpu().numpy()                  # (B, J, 3)
    root = m.root_pos.double().cpu().numpy()                                   # (B, T, 3)
    rest = rest_joints(m.scales.double()).cpu().numpy()                        # (B, J, 3) world rest joints
    head = SKELETON.index("head")
    group = SKELETON.joint_group[head]
    for b, name in enumerate(names):
        root_path = f"/World/{name}"
        UsdSkel.Root.Define(stage, root_path)
        frames = bone_frames(offsets[b])                                        # (J, 3, 3)
        local_offsets = offsets_in_frames(offsets[b], frames)                  # (J, 3)
        skel = _define_skeleton(stage, f"{root_path}/Skeleton", rest[b], local_offsets, frames)
        _define_animation(stage, skel, f"{root_path}/Animation", root[b], local_in_frames(rot[b], frames),
                          local_offsets)
        head_len = SKELETON.head_top * float(m.scales[b, 0] * m.scales[b, group])
        _define_body(stage, skel, f"{root_path}/Body", rest[b], (head, head_len), b)
        if present is not None:
            _author_visibility(stage.GetPrimAtPath(root_path), np.asarray(present[b], dtype=bool))
    if camera is not None:
        height = motion.camera_height if motion.camera_height is not None else 0.0
        _define_camera(stage, "/World/Camera", camera, np.array([0.0, float(height), 0.0]))
    return stage


def _author_visibility(prim: Usd.Prim, present: np.ndarray) -> None:
    """Visibility samples (held between them) where ``present`` (T,) changes; nothing if always present."""
    if present.all():
        return
    attr = UsdGeom.Imageable(prim).CreateVisibilityAttr()
    for t in range(len(present)):
        if t == 0 or present[t] != present[t - 1]:
            attr.Set(UsdGeom.Tokens.inherited if present[t] else UsdGeom.Tokens.invisible, float(t))


def bone_frames(offsets: np.ndarray, parents=PARENTS) -> np.ndarray:
    """Rest orientations (J, 3, 3) (column vectors, joint -> world) of the USD joint frames from the rest
    offsets (J, 3): y along the bone to the joint's child (of several, the one highest above it: the
    spine's), x kept as near the world's x as that allows (for a bone along x, z kept at the world's
    z); a joint without a child takes its parent's frame, so its bone continues the parent's. Joints
    come after their parents (``PARENTS``)."""
    J = len(offsets)
    children = [[c for c in range(J) if parents[c] == j] for j in range(J)]
    frames = np.zeros((J, 3, 3))
    for j in range(J):                                                         # parents come first
        if not children[j]:
            frames[j] = frames[parents[j]]
            continue
        y = offsets[max(children[j], key=lambda c: offsets[c][1])]
        y = y / np.linalg.norm(y)
        if abs(y[0]) < 0.9:
            z = np.cross([1.0, 0.0, 0.0], y)
            z /= np.linalg.norm(z)
            x = np.cross(y, z)
        else:
            x = np.cross(y, [0.0, 0.0, 1.0])
            x /= np.linalg.norm(x)
            z = np.cross(x, y)
        frames[j] = np.stack([x, y, z], -1)
    return frames


def local_in_frames(rot: np.ndarray, frames: np.ndarray, parents=PARENTS) -> np.ndarray:
    """Our local rotations (..., J, 3, 3) as rotations between the USD joint frames ``frames`` (J, 3, 3):
    ``F_parent^T R F_joint`` (the root's parent frame is the world's), so the joint's world frame is
    our world rotation times its rest frame."""
    return _parent_frames_t(frames, parents) @ rot @ frames


def offsets_in_frames(offsets: np.ndarray, frames: np.ndarray, parents=PARENTS) -> np.ndarray:
    """Our rest offsets (J, 3) (world axes) in the USD frame of each joint's parent (J, 3)."""
    return (_parent_frames_t(frames, parents) @ offsets[:, :, None])[..., 0]


def _parent_frames_t(frames: np.ndarray, parents=PARENTS) -> np.ndarray:
    """(J, 3, 3) transposed frame of each joint's parent (the world's for the root)."""
    return np.stack([frames[p].T if p >= 0 else np.eye(3) for p in parents])


def _define_skeleton(stage: Usd.Stage, path: str, rest: np.ndarray, local_offsets: np.ndarray,
                     frames: np.ndarray) -> UsdSkel.Skeleton:
    """Skeleton in the T-pose of this person's bone lengths. rest: (J, 3) world rest joints,
    local_offsets (J, 3) in the parents' frames (``offsets_in_frames``), frames (J, 3, 3) the joints'
    rest orientations (``bone_frames``)."""
    skel = UsdSkel.Skeleton.Define(stage, path)
    skel.CreateJointsAttr(joint_paths())
    skel.CreateJointNamesAttr(list(SKELETON.names))
    skel.CreateBindTransformsAttr(Vt.Matrix4dArray.FromNumpy(usd_matrix(frames, rest)))
    rest_local = local_offsets.copy()
    rest_local[0] = 0.0                                                        # root rest at the origin
    rest_rot = local_in_frames(np.eye(3), frames)                              # the T-pose: our rotations identity
    skel.CreateRestTransformsAttr(Vt.Matrix4dArray.FromNumpy(usd_matrix(rest_rot, rest_local)))
    return skel


def _define_animation(stage: Usd.Stage, skel: UsdSkel.Skeleton, path: str, root: np.ndarray,
                      local: np.ndarray, local_offsets: np.ndarray) -> None:
    """root (T, 3), local (T, J, 3, 3) rotations between the joint frames (``local_in_frames``),
    local_offsets (J, 3) in the parents' frames (``offsets_in_frames``). Samples at every time code,
    scales included (some viewers drop an animation with unauthored scales), each joint's rotations
    sign-continuous in time (``continuous_quaternions``: the hips' frames sit near a half turn)."""
    quat = continuous_quaternions(matrix_to_quaternion(torch.from_numpy(local))).numpy()   # (T, J, 4) wxyz
    T, J, _ = quat.shape
    anim = UsdSkel.Animation.Define(stage, path)
    anim.CreateJointsAttr(joint_paths())
    tr_attr, rot_attr, sc_attr = anim.CreateTranslationsAttr(), anim.CreateRotationsAttr(), anim.CreateScalesAttr()
    xyzw = np.ascontiguousarray(quat[..., [1, 2, 3, 0]], dtype=np.float32)    # Vt quat arrays are (x, y, z, w)
    ones = Vt.Vec3hArray.FromNumpy(np.ones((J, 3), np.float16))
    for t in range(T):
        tr = local_offsets.copy()
        tr[0] = root[t]
        tr_attr.Set(Vt.Vec3fArray.FromNumpy(tr.astype(np.float32)), Usd.TimeCode(t))
        rot_attr.Set(Vt.QuatfArray.FromNumpy(xyzw[t]), Usd.TimeCode(t))
        sc_attr.Set(ones, Usd.TimeCode(t))
    binding = UsdSkel.BindingAPI.Apply(skel.GetPrim())
    binding.CreateAnimationSourceRel().SetTargets([anim.GetPath()])


def bone_boxes(rest: np.ndarray, parents=PARENTS, width: float = BONE_WIDTH,
               head: tuple[int, float] | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One box per bone (parent -> child) in the rest pose, each bound to the parent joint.
    rest (J, 3) world rest joints; head = (joint, length) adds a box above that joint bound to it.
    Returns points (8N, 3), face vertex indices (6N*4,), joint index per point (8N,)."""
    segs = [(rest[p], rest[j], p) for j, p in enumerate(parents) if p >= 0]
    if head is not None:
        segs.append((rest[head[0]], rest[head[0]] + np.array([0.0, head[1], 0.0]), head[0]))
    corners = np.array([[-1, -1], [1, -1], [1, 1], [-1, 1]]) * width / 2
    quads = np.array([[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])
    pts, faces, idx = [], [], []
    for n, (a, c, joint) in enumerate(segs):
        d = (c - a) / max(np.linalg.norm(c - a), 1e-9)
        ref = np.array([1.0, 0, 0]) if abs(d[0]) < 0.9 else np.array([0, 1.0, 0])
        u = np.cross(d, ref)
        u /= np.linalg.norm(u)
        v = np.cross(d, u)
        ring = corners[:, :1] * u + corners[:, 1:] * v                          # (4, 3)
        pts.append(np.concatenate([a + ring, c + ring]))
        faces.append(quads + 8 * n)
        idx.append(np.full(8, joint))
    return np.concatenate(pts), np.concatenate(faces).ravel(), np.concatenate(idx)


def _define_body(stage: Usd.Stage, skel: UsdSkel.Skeleton, path: str, rest: np.ndarray,
                 head: tuple[int, float], b: int) -> None:
    """Box-per-bone mesh in the bind pose (rest (J, 3)), every vertex rigidly skinned (weight 1) to one joint."""
    pts, face_idx, joint_idx = bone_boxes(rest, head=head)
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(pts.astype(np.float32)))
    mesh.CreateFaceVertexCountsAttr([4] * (len(face_idx) // 4))
    mesh.CreateFaceVertexIndicesAttr(Vt.IntArray(face_idx.tolist()))
    mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)                   # flat boxes, not subdivided blobs
    mesh.CreateExtentAttr(UsdGeom.Mesh.ComputeExtent(mesh.GetPointsAttr().Get()))
    hue = np.array([[0.8, 0.35, 0.2], [0.2, 0.5, 0.85], [0.3, 0.7, 0.3], [0.75, 0.6, 0.2]])[b % 4]
    mesh.CreateDisplayColorAttr([Gf.Vec3f(*hue)])
    binding = UsdSkel.BindingAPI.Apply(mesh.GetPrim())
    binding.CreateSkeletonRel().SetTargets([skel.GetPath()])
    binding.CreateJointIndicesPrimvar(False, 1).Set(Vt.IntArray(joint_idx.tolist()))
    binding.CreateJointWeightsPrimvar(False, 1).Set(Vt.FloatArray([1.0] * len(joint_idx)))
    binding.CreateGeomBindTransformAttr(Gf.Matrix4d(1.0))


def _define_camera(stage: Usd.Stage, path: str, camera: Camera, position: np.ndarray) -> None:
    """Pinhole camera at ``position`` (the motion's world frame). USD cameras look along -Z with +Y up, OpenCV ones along +Z with +Y
    down: flip y and z. The lens as on a 36 mm wide sensor (only the ratios matter for the projection),
    in USD's lens units (``LENS_UNIT_MM``), so that viewers show the focal length in mm."""
    cam = UsdGeom.Camera.Define(stage, path)
    unit_per_px = SENSOR_WIDTH_MM / LENS_UNIT_MM / camera.width
    cam.CreateFocalLengthAttr(camera.focal * unit_per_px)
    cam.CreateHorizontalApertureAttr(camera.width * unit_per_px)
    cam.CreateVerticalApertureAttr(camera.height * unit_per_px)
    # the offsets place the film window's centre relative to the optical axis (USD y up, pixel v down)
    cam.CreateHorizontalApertureOffsetAttr((camera.width / 2 - camera.cx) * unit_per_px)
    cam.CreateVerticalApertureOffsetAttr((camera.cy - camera.height / 2) * unit_per_px)
    cam.CreateClippingRangeAttr(Gf.Vec2f(0.01, 1000.0))
    R = camera.R_c2w(torch.float64).numpy() @ np.diag([1.0, -1.0, -1.0])
    cam.AddTransformOp().Set(Gf.Matrix4d(usd_matrix(R, position).tolist()))


def write_usd(path, motion: Motion, camera: Camera | None = None, names: list[str] | None = None,
              present=None) -> None:
    """Write ``motion`` (every batch entry one person) to ``path`` (.usda text, .usdc/.usd binary);
    ``present`` (B, T) as ``build_stage``.
    Atomic: written to a temporary file in the same folder, then renamed; nothing left on failure."""
    path = Path(path)
    if path.suffix.lower() not in USD_EXTENSIONS:
        raise USDExportError(f"{path}: USD output must end in one of {', '.join(USD_EXTENSIONS)}")
    if not path.parent.is_dir():
        raise USDExportError(f"{path}: output folder {path.parent} does not exist")
    stage = build_stage(motion, camera, names, present=present)

    def export(tmp: Path) -> None:
        try:
            ok = stage.GetRootLayer().Export(str(tmp))
        except Tf.ErrorException:           # USD raises where it cannot open the file
            ok = False
        if not ok:
            raise USDExportError(f"{path}: USD could not write the file")
    atomic_write(path, export)


def _open(path_or_stage) -> Usd.Stage:
    if isinstance(path_or_stage, Usd.Stage):
        return path_or_stage
    stage = Usd.Stage.Open(str(path_or_stage))
    if stage is None:
        raise USDExportError(f"{path_or_stage}: not a readable USD file")
    return stage


def _skeleton_queries(stage: Usd.Stage) -> list[UsdSkel.SkeletonQuery]:
    cache = UsdSkel.Cache()
    queries = []
    for prim in stage.Traverse():
        if prim.IsA(UsdSkel.Root):
            cache.Populate(UsdSkel.Root(prim), Usd.PrimDefaultPredicate)
        elif prim.IsA(UsdSkel.Skeleton):
            queries.append(cache.GetSkelQuery(UsdSkel.Skeleton(prim)))
    if not queries:
        raise USDExportError(f"{stage.GetRootLayer().identifier}: no UsdSkel.Skeleton in the stage")
    return queries


def read_usd_joints(path_or_stage) -> np.ndarray:
    """World joint positions (P, T, J, 3) of every skeleton at time codes start .. end, evaluated by
    UsdSkel (SkeletonQuery.ComputeJointWorldTransforms), so it checks what a viewer would show."""
    stage = _open(path_or_stage)
    times = range(int(stage.GetStartTimeCode()), int(stage.GetEndTimeCode()) + 1)
    out = []
    for query in _skeleton_queries(stage):
        per_t = []
        for t in times:
            xf = query.ComputeJointWorldTransforms(UsdGeom.XformCache(Usd.TimeCode(t)))
            per_t.append(np.array(xf)[:, 3, :3])                               # row-vector: translation row
        out.append(np.stack(per_t))
    return np.stack(out)


def read_usd_joint_names(path_or_stage) -> list[str]:
    """Joint names (last path element) of the first skeleton."""
    order = _skeleton_queries(_open(path_or_stage))[0].GetJointOrder()
    return [Sdf.Path(str(p)).name for p in order]
