"""BVH export read back by our own BVH reader (an independent parse and FK): the joints come back where
our forward kinematics puts them, for random poses, proportions and any frame rate."""
import math

import numpy as np
import pytest
import torch

from seqprior.bvh import bvh_forward_kinematics, read_bvh
from seqprior.bvh_export import bvh_paths, bvh_text, hierarchy_order
from seqprior.motion import Motion
from seqprior.rotations import axis_angle_to_matrix
from seqprior.skeleton import JOINT_NAMES, PARENTS


def _motion(B: int = 2, T: int = 7, fps: float = 25.0) -> Motion:
    g = torch.Generator().manual_seed(0)
    rot = axis_angle_to_matrix(1.2 * torch.randn(B, T, 22, 3, generator=g, dtype=torch.float64))
    root = torch.tensor([0.5, 0.9, 4.0], dtype=torch.float64) + 0.3 * torch.randn(B, T, 3, generator=g,
                                                                                 dtype=torch.float64)
    return Motion(root, rot, torch.zeros(B, T, 4), 0.8 + 0.4 * torch.rand(B, 4, generator=g, dtype=torch.float64), fps)


@pytest.mark.parametrize("b", [0, 1])
def test_bvh_round_trip_through_our_reader(tmp_path, b):
    motion = _motion()
    path = tmp_path / "p.bvh"
    path.write_text(bvh_text(motion, b))
    clip = read_bvh(path, skip_first_frame=False)
    assert sorted(clip.names) == sorted(JOINT_NAMES) and clip.fps == pytest.approx(25.0)
    assert [clip.parents[clip.names.index(n)] for n in JOINT_NAMES[1:]] == \
        [clip.names.index(JOINT_NAMES[p]) for p in PARENTS[1:]]
    pos, _ = bvh_forward_kinematics(clip, unit_scale=0.01)                     # cm -> m
    order = [clip.names.index(n) for n in JOINT_NAMES]
    want = motion.fk()[0][b].numpy()
    np.testing.assert_allclose(pos[:, order].numpy(), want, atol=1e-6)        # 5 decimals of a cm


def test_bvh_channels_continuous_through_turns(tmp_path):
    """A body turning twice, its joints swinging out past a quarter turn: no channel jumps between
    frames (curves through a jump of a turn spin the joint), and the file still reads back to our FK."""
    n = 80
    t = torch.linspace(0, 1, n, dtype=torch.float64)
    aa = torch.zeros(n, 22, 3, dtype=torch.float64)
    aa[:, 0, 1] = 4 * math.pi * t                                                  # two turns about up
    aa[:, 1:, 0] = 2.2 * torch.sin(2 * math.pi * t)[:, None]                       # swings past 90 degrees
    aa[:, 1:, 2] = 0.4
    motion = Motion(torch.tensor([0.0, 0.9, 4.0], dtype=torch.float64).expand(1, n, 3).clone(),
                    axis_angle_to_matrix(aa)[None], torch.zeros(1, n, 4), torch.ones(1, 4, dtype=torch.float64), 30.0)
    path = tmp_path / "turn.bvh"
    path.write_text(bvh_text(motion, 0))
    clip = read_bvh(path, skip_first_frame=False)
    rows = clip.motion                                                             # (n, C) the file's channels
    assert rows.shape == (n, 3 + 22 * 3)
    assert np.abs(np.diff(rows[:, 3:], axis=0)).max() < 30.0                      # degrees per frame
    pos, _ = bvh_forward_kinematics(clip, unit_scale=0.01)
    order = [clip.names.index(n) for n in JOINT_NAMES]
    np.testing.assert_allclose(pos[:, order].numpy(), motion.fk()[0][0].numpy(), atol=1e-6)


def test_hierarchy_order_lists_parents_first_depth_first():
    order = hierarchy_order()
    assert sorted(order) == list(range(22)) and order[0] == 0
    seen = set()
    for j in order:
        assert PARENTS[j] < 0 or PARENTS[j] in seen
        seen.add(j)


def test_one_file_per_person(tmp_path):
    assert bvh_paths(tmp_path / "a.bvh", 1) == [tmp_path / "a.bvh"]
    assert bvh_paths(tmp_path / "a.bvh", 3) == [tmp_path / f"a_{p}.bvh" for p in range(3)]
    assert bvh_paths(tmp_path / "a.bvh", 12)[-1] == tmp_path / "a_11.bvh"
    assert bvh_paths(tmp_path / "a.bvh", 12)[0] == tmp_path / "a_00.bvh"


def test_save_bvh_writes_one_file_per_person_and_nothing_on_failure(tmp_path, monkeypatch):
    motion = _motion(B=2)
    paths = motion.save_bvh(tmp_path / "out.bvh")
    assert paths == [tmp_path / "out_0.bvh", tmp_path / "out_1.bvh"] and all(p.is_file() for p in paths)
    assert motion[0:1].save_bvh(tmp_path / "one.bvh") == [tmp_path / "one.bvh"]
    import seqprior.bvh_export as be
    calls = []

    def failing(m, b):
        calls.append(b)
        if b == 1:
            raise RuntimeError("disk full")
        return "HIERARCHY\n"
    monkeypatch.setattr(be, "bvh_text", failing)
    with pytest.raises(RuntimeError):
        motion.save_bvh(tmp_path / "bad.bvh")
    assert calls == [0, 1] and not list(tmp_path.glob("bad*")) and not list(tmp_path.glob(".*tmp*"))


def test_write_bvh_refuses_what_it_cannot_write(tmp_path):
    from seqprior.bvh_export import BVHExportError
    with pytest.raises(BVHExportError, match="fps > 0"):
        _motion(B=1, fps=0.0).save_bvh(tmp_path / "a.bvh")
    with pytest.raises(BVHExportError, match="does not exist"):
        _motion(B=1).save_bvh(tmp_path / "no" / "a.bvh")
    assert not list(tmp_path.iterdir())
