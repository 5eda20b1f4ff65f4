"""The USD through Blender's own importer, the contract's real client: each person an armature of 22
bones with their heads on our joints at every frame, a mesh skinned to it, the camera projecting
like ours. Needs a Python with ``bpy`` (PyPI, about 1 GB: not a CI dependency): the current one, or
the one ``SEQPRIOR_BLENDER_PYTHON`` names; skipped otherwise."""
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from seqprior import Camera, Motion
from seqprior import usd_export as ue
from seqprior.rotations import axis_angle_to_matrix
from seqprior.skeleton import JOINT_NAMES, PARENTS

BLENDER_PYTHON = os.environ.get("SEQPRIOR_BLENDER_PYTHON") or (
    sys.executable if importlib.util.find_spec("bpy") else None)
pytestmark = pytest.mark.skipif(BLENDER_PYTHON is None,
                                reason="needs bpy: set SEQPRIOR_BLENDER_PYTHON to a Python that has it")
P, T = 2, 8


def random_motion() -> Motion:
    """P people in random poses and proportions, T frames at 25 fps."""
    g = torch.Generator().manual_seed(0)
    rot = axis_angle_to_matrix(0.6 * torch.randn(P, T, 22, 3, generator=g))
    root = torch.tensor([0.0, 1.0, 4.0]) + 0.3 * torch.randn(P, T, 3, generator=g)
    return Motion(root, rot, torch.zeros(P, T, 4), 0.8 + 0.4 * torch.rand(P, 4, generator=g), fps=25.0)


@pytest.fixture(scope="module", params=[".usda", ".usdc"])
def imported(request, tmp_path_factory):
    """Two people in random poses and proportions, a pitched and rolled off-centre camera, written to
    text or binary USD and read back by Blender: (motion, camera, points, Blender's dump). Person 1 is
    not present in the first 3 frames (invisible there, as the CLI writes a track that starts late):
    Blender does not read animated visibility, but must still import that person whole."""
    motion = random_motion()
    camera = Camera(640, 480, focal=500.0, cx=300.0, cy=250.0, pitch=0.2, roll=0.1)
    d = tmp_path_factory.mktemp("blender")
    out = d / f"out{request.param}"
    present = np.ones((P, T), dtype=bool)
    present[1, :3] = False
    ue.write_usd(out, motion, camera, present=present)
    points = [[0.4, 1.2, 3.0], [-1.0, 0.8, 5.0], [0.2, 0.3, 2.0]]
    (d / "points.json").write_text(json.dumps({"points": points, "width": camera.width, "height": camera.height}))
    return motion, camera, points, blender_dump(out, d / "points.json")


def blender_dump(path: Path, points: Path) -> dict:
    """``blender_import.py``'s dump of ``path`` as Blender imports it."""
    helper = Path(__file__).with_name("blender_import.py")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}       # nothing of ours in Blender's process
    got = path.with_name(path.name + ".got.json")
    subprocess.run([BLENDER_PYTHON, str(helper), str(path), str(points), str(got)],
                   check=True, capture_output=True, env=env, timeout=300)
    return json.loads(got.read_text())


def person(armature: dict) -> int:
    """Which person an imported armature is, from its parent ``Person_<p>``."""
    return int(armature["parent"].split("_")[-1])


def test_each_person_imports_as_an_armature_of_our_22_joints(imported):
    _, _, _, got = imported
    arms = got["armatures"]
    assert sorted(a["parent"] for a in arms.values()) == [f"Person_{p}" for p in range(P)]
    for a in arms.values():
        assert sorted(a["bones"]) == sorted(JOINT_NAMES)
    assert got["frame_range"] == [0, T - 1]


def test_bone_heads_sit_on_our_joints_at_every_frame(imported):
    motion, _, _, got = imported
    joints = motion.fk()[0].double().numpy()                                  # (P, T, 22, 3) Y up
    for a in got["armatures"].values():
        p = person(a)
        order = [JOINT_NAMES.index(n) for n in a["bones"]]
        np.testing.assert_allclose(np.array(a["heads"]), joints[p][:, order], atol=1e-4)


def test_each_bone_points_at_its_child(imported):
    """Blender draws a bone along its joint frame's y axis: ``usd_export.bone_frames`` puts that on the
    bone to the child, so a leg bone points down the leg at every frame, not up."""
    _, _, _, got = imported
    for a in got["armatures"].values():
        heads, tails = np.array(a["heads"]), np.array(a["tails"])                # (T, 22, 3)
        for i, name in enumerate(a["bones"]):
            kids = [k for k, n in enumerate(a["bones"]) if PARENTS[JOINT_NAMES.index(n)] == JOINT_NAMES.index(name)]
            if len(kids) != 1:
                continue
            bone, to_child = tails[:, i] - heads[:, i], heads[:, kids[0]] - heads[:, i]
            cos = (bone * to_child).sum(-1) / np.linalg.norm(bone, axis=-1) / np.linalg.norm(to_child, axis=-1)
            assert cos.min() > 0.9999, name


def test_each_mesh_is_skinned_to_its_armature(imported):
    _, _, _, got = imported
    arms = got["armatures"]
    assert len(got["meshes"]) == P
    assert sorted(m["armature"] for m in got["meshes"]) == sorted(arms)
    for m in got["meshes"]:
        assert m["groups"] and set(m["groups"]) <= set(arms[m["armature"]]["bones"])


def test_each_mesh_follows_its_skeleton_as_blender_deforms_it(imported):
    """Each bone box's start face on its parent joint at every frame, as in ``test_usd``'s UsdSkel check."""
    motion, _, _, got = imported
    joints = motion.fk()[0].double().numpy()
    parents = [p for p in PARENTS if p >= 0]
    for m in got["meshes"]:
        p = person(got["armatures"][m["armature"]])
        pts = np.array(m["points"])                                               # (T, V, 3)
        starts = pts.reshape(T, -1, 8, 3)[:, :21, :4].mean(2)                     # bone boxes 0..20, parent end
        np.testing.assert_allclose(starts, joints[p][:, parents], atol=1e-4)


def test_the_camera_projects_like_ours(imported):
    _, camera, points, got = imported
    uv, _ = camera.project(torch.tensor(points, dtype=torch.float64))
    np.testing.assert_allclose(np.array(got["camera_uv"]), uv.numpy(), atol=0.05)


def test_the_camera_lens_reads_in_millimetres(imported):
    _, camera, _, got = imported
    lens, sensor = got["camera_mm"]
    assert sensor == pytest.approx(36.0, rel=1e-5)
    assert lens == pytest.approx(36.0 * camera.focal / camera.width, rel=1e-5)


def test_bvh_imports_with_bone_heads_on_our_joints(tmp_path):
    """The .bvh output through Blender's Motion Capture importer (centimetres, Y up): one armature of
    our 22 joints, at the file's frame rate, each bone head on our joint at every frame."""
    from seqprior.bvh_export import bvh_text
    motion = random_motion()
    path = tmp_path / "person.bvh"
    path.write_text(bvh_text(motion, 1))
    (tmp_path / "points.json").write_text(json.dumps({"points": [], "width": 1, "height": 1}))
    got = blender_dump(path, tmp_path / "points.json")
    (arm,) = got["armatures"].values()
    assert sorted(arm["bones"]) == sorted(JOINT_NAMES) and got["fps"] == 25.0
    order = [JOINT_NAMES.index(n) for n in arm["bones"]]
    np.testing.assert_allclose(np.array(arm["heads"]), motion.fk()[0][1].double().numpy()[:, order], atol=1e-4)
