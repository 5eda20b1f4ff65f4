import math

import numpy as np
import pytest
import torch
from pxr import Gf, Usd, UsdGeom, UsdSkel

from seqprior import Camera, Motion
from seqprior import usd_export as ue
from seqprior.rotations import axis_angle_to_matrix, axis_rotation
from seqprior.skeleton import JOINT_NAMES, PARENTS, SKELETON, scaled_offsets

B, T = 2, 10


@pytest.fixture(scope="module")
def motion() -> Motion:
    g = torch.Generator().manual_seed(0)
    rot = axis_angle_to_matrix(torch.randn(B, T, 22, 3, generator=g))
    root = torch.tensor([0.0, -1.2, 4.0]) + torch.randn(B, T, 3, generator=g)
    scales = 0.8 + 0.4 * torch.rand(B, 4, generator=g)
    return Motion(root, rot, torch.rand(B, T, 4, generator=g), scales, fps=25.0)


@pytest.fixture(scope="module")
def camera() -> Camera:
    return Camera(640, 480, focal=500.0, cx=300.0, cy=250.0, pitch=0.2, roll=0.1)


@pytest.fixture(scope="module")
def stage(motion, camera) -> Usd.Stage:
    return ue.build_stage(motion, camera)


def test_readback_matches_fk(stage, motion):
    got = ue.read_usd_joints(stage)
    assert got.shape == (B, T, 22, 3)
    np.testing.assert_allclose(got, motion.fk()[0].numpy(), atol=1e-4)
    assert ue.read_usd_joint_names(stage) == list(JOINT_NAMES)


@pytest.mark.parametrize("ext", [".usda", ".usdc", ".usd"])
def test_file_roundtrip(tmp_path, motion, camera, ext):
    path = tmp_path / f"out{ext}"
    ue.write_usd(path, motion, camera)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]           # no temp file left
    np.testing.assert_allclose(ue.read_usd_joints(path), motion.fk()[0].numpy(), atol=1e-4)
    assert (path.read_bytes()[:8] == b"#usda 1.") == (ext == ".usda")   # .usdc / .usd are binary crate files


def test_stage_metadata(stage):
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert stage.GetTimeCodesPerSecond() == 25.0 and stage.GetFramesPerSecond() == 25.0
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0, T - 1)
    assert stage.GetDefaultPrim().GetPath() == "/World"


def test_skeleton_and_animation_samples(stage, motion):
    for b in range(B):
        skel = UsdSkel.Skeleton(stage.GetPrimAtPath(f"/World/Person_{b}/Skeleton"))
        assert stage.GetPrimAtPath(f"/World/Person_{b}").IsA(UsdSkel.Root)
        joints = list(skel.GetJointsAttr().Get())
        assert [j.split("/")[-1] for j in joints] == list(JOINT_NAMES)
        assert all(p < 0 or j.startswith(joints[p] + "/") for j, p in zip(joints, PARENTS))
        anim = UsdSkel.BindingAPI(skel).GetAnimationSource()
        assert anim.IsA(UsdSkel.Animation)
        anim = UsdSkel.Animation(anim)
        for attr in (anim.GetTranslationsAttr(), anim.GetRotationsAttr(), anim.GetScalesAttr()):
            assert attr.GetTimeSamples() == list(range(T))
        tr = np.array(anim.GetTranslationsAttr().Get(3))
        np.testing.assert_allclose(tr[0], motion.root_pos[b, 3].numpy(), atol=1e-6)
        off = scaled_offsets(motion.scales[b]).double().numpy()
        frames = ue.bone_frames(off)
        up_t = np.stack([frames[p].T for p in PARENTS[1:]])                     # offsets in the parents' frames
        np.testing.assert_allclose(tr[1:], (up_t @ off[1:, :, None])[..., 0], atol=1e-6)
        np.testing.assert_allclose(np.linalg.norm(tr[1:], axis=-1), np.linalg.norm(off[1:], axis=-1), atol=1e-6)
        np.testing.assert_array_equal(np.array(anim.GetScalesAttr().Get(7)), 1.0)


def test_each_joint_frame_points_along_its_bone(stage, motion):
    """A joint's USD frame has its y axis on the bone to its child (of several, the spine's) in every
    pose, which is how a DCC draws the bone; its frame is orthonormal and right-handed."""
    cache = UsdSkel.Cache()
    cache.Populate(UsdSkel.Root(stage.GetPrimAtPath("/World/Person_0")), Usd.PrimDefaultPredicate)
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Person_0/Skeleton")))
    pos = motion.fk()[0][0].double().numpy()                                     # (T, 22, 3)
    main = {"pelvis": "spine1", "spine3": "neck"}
    for t in (0, 4):
        world = np.array(query.ComputeJointWorldTransforms(UsdGeom.XformCache(Usd.TimeCode(t))))  # (J, 4, 4) rows
        R = np.swapaxes(world[:, :3, :3], -1, -2)                                 # ours: columns are the axes
        np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-5)
        np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-5)
        for j, name in enumerate(JOINT_NAMES):
            kids = [c for c, p in enumerate(PARENTS) if p == j]
            if not kids:
                continue
            c = JOINT_NAMES.index(main[name]) if len(kids) > 1 else kids[0]
            d = (pos[t, c] - pos[t, j]) / np.linalg.norm(pos[t, c] - pos[t, j])
            np.testing.assert_allclose(R[j][:, 1], d, atol=1e-5)


def test_transpose_convention():
    """Our column-vector R @ v + t equals USD's row vector v * M for M = usd_matrix(R, t)."""
    R = axis_angle_to_matrix(torch.tensor([0.3, -1.1, 0.7], dtype=torch.float64)).numpy()
    t, v = np.array([0.5, -0.2, 1.5]), np.array([0.1, 0.7, -0.4])
    M = Gf.Matrix4d(ue.usd_matrix(R, t).tolist())
    np.testing.assert_allclose(np.array(M.Transform(Gf.Vec3d(*v))), R @ v + t, atol=1e-12)
    np.testing.assert_allclose(np.array(M.ExtractRotationMatrix()), R.T, atol=1e-12)


def test_single_rotated_joint_through_usdskel():
    """Bend only the left knee by 90 degrees about X: the ankle moves as our R @ offset says."""
    rot = torch.eye(3).expand(1, 1, 22, 3, 3).clone()
    knee, ankle = SKELETON.index("left_knee"), SKELETON.index("left_ankle")
    rot[0, 0, knee] = axis_rotation("X", torch.tensor(math.pi / 2))
    m = Motion(torch.zeros(1, 1, 3), rot, torch.zeros(1, 1, 4))
    got = ue.read_usd_joints(ue.build_stage(m))[0, 0]
    off = scaled_offsets(None)[ankle]
    np.testing.assert_allclose(got[ankle] - got[knee], (rot[0, 0, knee] @ off).numpy(), atol=1e-6)


def test_mesh_bound_and_follows_skeleton(stage, motion):
    """Each bone box's start face sits on its parent joint, in the bind pose and after skinning."""
    cache = UsdSkel.Cache()
    root = UsdSkel.Root(stage.GetPrimAtPath("/World/Person_1"))
    cache.Populate(root, Usd.PrimDefaultPredicate)
    mesh = stage.GetPrimAtPath("/World/Person_1/Body")
    assert mesh.HasAPI(UsdSkel.BindingAPI)
    binding = UsdSkel.BindingAPI(mesh)
    assert binding.GetSkeletonRel().GetTargets() == ["/World/Person_1/Skeleton"]
    assert binding.GetJointIndicesPrimvar().GetElementSize() == 1
    assert cache.GetSkinningQuery(mesh).HasJointInfluences()
    query = cache.GetSkelQuery(UsdSkel.Skeleton(stage.GetPrimAtPath("/World/Person_1/Skeleton")))
    pts = np.array(UsdGeom.Mesh(mesh).GetPointsAttr().Get(), np.float64)
    jidx = np.array(binding.GetJointIndicesPrimvar().Get())
    starts = pts.reshape(-1, 8, 3)[:21, :4].mean(1)                     # bone boxes 0..20, parent end
    parents = [p for p in PARENTS if p >= 0]
    t = 6
    skin = np.array(query.ComputeSkinningTransforms(Usd.TimeCode(t)))   # (J, 4, 4) row-vector
    posed = np.einsum("ni,nij->nj", np.c_[pts, np.ones(len(pts))], skin[jidx])[:, :3]
    posed_starts = posed.reshape(-1, 8, 3)[:21, :4].mean(1)
    np.testing.assert_allclose(posed_starts, motion.fk()[0][1, t, parents].numpy(), atol=1e-4)
    rest = np.array(query.GetJointWorldBindTransforms())[:, 3, :3]
    np.testing.assert_allclose(starts, rest[parents], atol=1e-5)


def test_camera_projects_like_ours(stage, camera):
    prim = stage.GetPrimAtPath("/World/Camera")
    assert prim.IsA(UsdGeom.Camera)
    frustum = UsdGeom.Camera(prim).GetCamera(Usd.TimeCode.Default()).frustum
    view, proj = frustum.ComputeViewMatrix(), frustum.ComputeProjectionMatrix()
    X = torch.tensor([[0.4, -0.3, 3.0], [-1.0, 0.8, 5.0], [0.0, 0.5, 2.0]], dtype=torch.float64)
    uv, _ = camera.project(X)
    for x, (u, v) in zip(X.tolist(), uv.tolist()):
        ndc = proj.Transform(view.Transform(Gf.Vec3d(*x)))
        assert abs((ndc[0] + 1) / 2 * camera.width - u) < 1e-3
        assert abs((1 - ndc[1]) / 2 * camera.height - v) < 1e-3


def test_camera_lens_is_in_usd_lens_units(stage, camera):
    """USD's focal length and apertures are in tenths of a scene unit (mm on a centimetre stage): on
    our metre stage a 36 mm sensor is authored 0.36, else viewers show a lens of metres."""
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    mm = UsdGeom.GetStageMetersPerUnit(stage) * 1000 / 10                      # one lens unit in mm
    assert cam.GetHorizontalApertureAttr().Get() * mm == pytest.approx(36.0)
    assert cam.GetFocalLengthAttr().Get() * mm == pytest.approx(36.0 * camera.focal / camera.width)
    assert cam.GetVerticalApertureAttr().Get() * mm == pytest.approx(36.0 * camera.height / camera.width)


def test_usd_validation_reports_no_errors(stage):
    UsdValidation = pytest.importorskip("pxr.UsdValidation")
    registry = UsdValidation.ValidationRegistry()
    errors = UsdValidation.ValidationContext(registry.GetOrLoadAllValidators()).Validate(stage)
    bad = [e.GetErrorAsString() for e in errors if e.GetType() == UsdValidation.ValidationErrorType.Error]
    assert not bad, bad


def test_atomic_write_leaves_nothing_on_failure(tmp_path, motion, monkeypatch):
    path = tmp_path / "out.usda"
    path.write_text("previous")

    def boom(*args, **kwargs):
        raise RuntimeError("disk on fire")
    monkeypatch.setattr(ue, "_define_body", boom)                       # fails after the skeleton is authored
    with pytest.raises(RuntimeError, match="disk on fire"):
        ue.write_usd(path, motion)
    assert [p.name for p in tmp_path.iterdir()] == ["out.usda"] and path.read_text() == "previous"


def test_bad_arguments(tmp_path, motion):
    with pytest.raises(ue.USDExportError, match="must end in"):
        ue.write_usd(tmp_path / "out.txt", motion)
    with pytest.raises(ue.USDExportError, match="prim names"):
        ue.write_usd(tmp_path / "out.usda", motion, names=["a", "a"])
    assert not list(tmp_path.iterdir())


def test_person_invisible_where_not_present(motion):
    """``present`` hides a person (root, skeleton and mesh) outside its track; poses stay authored."""
    present = np.ones((B, T), dtype=bool)
    present[1, :3] = present[1, -2:] = False
    stage = ue.build_stage(motion, present=present)
    roots = [UsdGeom.Imageable(stage.GetPrimAtPath(f"/World/Person_{b}")) for b in range(B)]
    assert not roots[0].GetVisibilityAttr().HasAuthoredValue()          # always present: nothing authored
    body = UsdGeom.Imageable(stage.GetPrimAtPath("/World/Person_1/Body"))
    for t in range(T):
        want = UsdGeom.Tokens.inherited if present[1, t] else UsdGeom.Tokens.invisible
        assert roots[1].ComputeVisibility(t) == want and body.ComputeVisibility(t) == want
    np.testing.assert_allclose(ue.read_usd_joints(stage), motion.fk()[0].numpy(), atol=1e-4)


def test_rotation_samples_sign_continuous():
    """A body turning twice on the spot, its joints swinging: consecutive rotation samples lie on the
    same side (the hips' USD frames sit near a half turn, where samples taken with w >= 0 flip), so a
    tool interpolating the samples' components between time codes turns the short way; UsdSkel's
    joints still match our forward kinematics."""
    n = 60
    t = torch.linspace(0, 1, n, dtype=torch.float64)
    swing = 0.6 * torch.sin(8 * math.pi * t)[:, None, None] * torch.tensor([1.0, 0.2, 0.1], dtype=torch.float64)
    rot = axis_angle_to_matrix(swing.expand(n, 22, 3).clone())
    rot[:, 0] = axis_rotation("Y", 4 * math.pi * t)                                  # two turns
    motion = Motion(torch.tensor([0.0, -1.0, 4.0], dtype=torch.float64).expand(1, n, 3).clone(), rot[None],
                    torch.zeros(1, n, 4), torch.ones(1, 4, dtype=torch.float64), fps=30.0)
    stage = ue.build_stage(motion)
    attr = UsdSkel.Animation(stage.GetPrimAtPath("/World/Person_0/Animation")).GetRotationsAttr()
    q = np.array([[[x.GetReal(), *x.GetImaginary()] for x in attr.Get(k)] for k in range(n)])  # (n, 22, 4)
    assert ((q[1:] * q[:-1]).sum(-1) > 0).all()
    np.testing.assert_allclose(ue.read_usd_joints(stage), motion.fk()[0].numpy(), atol=1e-4)
