"""The training data pipeline (seqprior.data): windows, augmentation, batches, validation."""
import math
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from seqprior.data import (Batch, DataConfig, DataError, MotionWindows, TrainingData, mirror_motion,
                           place_motion, validation_batches)
from seqprior.motion import FEATURE_DIM, Motion
from seqprior.rotations import axis_rotation, yaw_matrix

CMU = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "cmu"
SHORT_CLIPS = ("05_01", "05_03")         # the two shortest CMU clips: fast to retarget


def long_clip(T: int = 200, seed: int = 0) -> Motion:
    """Stand-in long clip (batch 1) in a ground frame: walking along a curve, joints waving."""
    g = torch.Generator().manual_seed(seed)
    t = torch.arange(T) / 30.0
    yaw = 0.3 * t
    root = torch.stack([torch.sin(yaw) * 3, torch.full_like(t, 0.93), 1.1 * t], -1)
    rot = torch.eye(3).repeat(T, 22, 1, 1)
    rot[:, 0] = yaw_matrix(yaw)
    for j in range(1, 22):
        a, f = torch.rand(2, generator=g)
        rot[:, j] = axis_rotation("XYZ"[j % 3], 0.5 * a * torch.sin(2 * math.pi * (0.5 + f) * t))
    contacts = (torch.sin(2 * math.pi * t[:, None] + torch.tensor([0.0, 0.2, math.pi, math.pi + 0.2])) > 0).float()
    scales = torch.tensor([[1.05, 0.8, 1.0, 1.1]])
    return Motion(root, rot, contacts, scales, 30.0)


def pairwise(p: torch.Tensor) -> torch.Tensor:
    """(T, J, 3) -> (T*J, T*J) distances between all joints of all frames."""
    p = p.flatten(0, 1)
    return (p[:, None] - p[None]).norm(dim=-1)


@pytest.fixture(scope="module")
def bvh_dir(tmp_path_factory):
    if not all((CMU / f"{s}.bvh").exists() for s in SHORT_CLIPS):
        pytest.skip("CMU clips not available")
    d = tmp_path_factory.mktemp("bvh")
    for s in SHORT_CLIPS:
        (d / f"{s}.bvh").symlink_to(CMU / f"{s}.bvh")
    return str(d)


def test_windows_exact_at_natural_speed():
    clip = long_clip()
    win = MotionWindows([clip], frames=32)
    m = win.sample(8, torch.Generator().manual_seed(0))
    assert m.root_pos.shape == (8, 32, 3) and m.rot.shape == (8, 32, 22, 3, 3) and m.contacts.shape == (8, 32, 4)
    # natural speed, no mirror: every window is a contiguous slice of the clip, turned and moved
    # rigidly on the ground (rotations via the 6D round trip)
    for b in range(8):
        err = (clip.rot[0, :-31, 1] - m.rot[b, 0, 1]).flatten(1).norm(dim=-1)
        start = int(err.argmin())
        ref = clip[0:1]
        assert torch.allclose(m.rot[b, :, 1:], ref.rot[0, start:start + 32, 1:], atol=1e-5)
        assert torch.equal(m.contacts[b], ref.contacts[0, start:start + 32])
        assert torch.allclose(m.root_pos[b, :, 1], ref.root_pos[0, start:start + 32, 1], atol=1e-5)
        p, q = m.fk()[0][b], ref.fk()[0][0, start:start + 32]
        assert torch.allclose(pairwise(p), pairwise(q), atol=1e-4)


def test_windows_reversed_are_the_clip_played_backwards():
    clip = long_clip()
    win = MotionWindows([clip], frames=32, reverse_prob=1.0)
    m = win.sample(6, torch.Generator().manual_seed(0))
    ref = clip[0:1]
    for b in range(6):
        back = m.rot[b].flip(0)                                       # forwards again
        err = (ref.rot[0, :-31, 1] - back[0, 1]).flatten(1).norm(dim=-1)
        start = int(err.argmin())
        assert torch.allclose(back[:, 1:], ref.rot[0, start:start + 32, 1:], atol=1e-5)
        assert torch.equal(m.contacts[b].flip(0), ref.contacts[0, start:start + 32])
        assert torch.allclose(m.root_pos[b, :, 1].flip(0), ref.root_pos[0, start:start + 32, 1], atol=1e-5)


def test_windows_speed_resample():
    clip = long_clip()
    clip.root_pos[..., 0] = 0                                         # straight on at 1.1 m/s
    win = MotionWindows([clip], frames=32, speed_range=(1.25, 1.25))
    m = win.sample(4, torch.Generator().manual_seed(1))
    step = (m.root_pos[:, 1:] - m.root_pos[:, :-1])[..., [0, 2]].norm(dim=-1)
    assert torch.allclose(step, torch.full_like(step, 1.1 / 30 * 39 / 31), atol=1e-4)   # 40 frames -> 32
    R = m.rot
    eye = torch.eye(3).expand_as(R)
    assert torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-5)  # resampled rotations stay rotations
    assert set(m.contacts.unique().tolist()) <= {0.0, 1.0}


def test_windows_slow_a_short_clip_down_to_fill_them():
    clip = long_clip(T=20)
    clip.root_pos[..., 0] = 0                                         # straight on at 1.1 m/s
    for too_short in ({"speed_range": (0.8, 1.25)}, {"short_clip_speed": 0.7}):   # 32 or 23 frames needed
        with pytest.raises(DataError):
            MotionWindows([clip], frames=32, **too_short)
    win = MotionWindows([clip], frames=32, speed_range=(0.8, 1.25), short_clip_speed=0.5)
    m = win.sample(4, torch.Generator().manual_seed(1))
    # every window is the whole clip (20 frames), resampled to 32: the first and last frames are the clip's
    assert torch.allclose(m.rot[:, 0, 1:], clip.rot[0, 0, 1:].expand(4, -1, -1, -1), atol=1e-5)
    assert torch.allclose(m.rot[:, -1, 1:], clip.rot[0, -1, 1:].expand(4, -1, -1, -1), atol=1e-5)
    step = (m.root_pos[:, 1:] - m.root_pos[:, :-1])[..., [0, 2]].norm(dim=-1)
    assert torch.allclose(step, torch.full_like(step, 1.1 / 30 * 19 / 31), atol=1e-4)   # 20 frames -> 32


def test_mirror_twice_is_identity_and_mirrors_positions():
    m = long_clip(T=40)
    mm = mirror_motion(m)
    back = mirror_motion(mm)
    assert torch.allclose(back.root_pos, m.root_pos) and torch.allclose(back.rot, m.rot, atol=1e-6)
    assert torch.equal(back.contacts, m.contacts)
    from seqprior.skeleton import SKELETON
    p, pm = m.fk()[0], mm.fk()[0]
    expect = p[:, :, list(SKELETON.mirror)] * torch.tensor([-1.0, 1.0, 1.0])
    assert torch.allclose(pm, expect, atol=1e-5)
    assert torch.equal(mm.contacts, m.contacts[..., [2, 3, 0, 1]])
    partial = mirror_motion(m, torch.tensor([False]))
    assert torch.equal(partial.root_pos, m.root_pos)


def test_place_motion_rigid_on_the_ground():
    m = long_clip(T=40)
    pl = place_motion(m, torch.tensor([1.0]), torch.tensor([[2.0, 5.0, -1.0]]))
    p, q = m.fk()[0], pl.fk()[0]
    assert torch.allclose(pairwise(p[0]), pairwise(q[0]), atol=1e-4)
    assert torch.allclose(p[..., 1], q[..., 1], atol=1e-5)           # heights unchanged
    assert torch.allclose(pl.root_pos[0, :, [0, 2]].mean(0), torch.tensor([2.0, -1.0]), atol=1e-5)


def check_batch(b: Batch, B: int, T: int) -> None:
    assert b.x0.shape == (B, T, FEATURE_DIM) and b.scales.shape == (B, 4)
    assert b.kp2d.shape == (B, T, 25, 3) and b.rays.shape == (B, T, 25, 3) and b.kp_clean.shape == (B, T, 25, 3)
    assert b.vis.shape == (B, T, 25) and b.ground_y.shape == (B,) and b.cams.batch == B
    assert torch.isfinite(b.x0).all() and torch.isfinite(b.rays).all()
    motion = Motion.from_features(b.x0, b.scales)
    feet = motion.fk()[0][..., [7, 8, 10, 11], 1]                       # ankles and feet
    low = feet.amin((1, 2)) - b.ground_y                                # lowest foot above the ground
    assert (low > -0.05).all() and (low < 0.3).all()
    assert (motion.root_pos[..., 2] > 0).float().mean() > 0.95          # in front of the camera
    assert (b.vis > 0).float().mean() > 0.3


def test_synthetic_batches_deterministic():
    cfg = DataConfig(frames=16, batch_size=6)
    data = TrainingData(cfg, seed=0)
    a, b = data.batch(torch.Generator().manual_seed(3)), data.batch(torch.Generator().manual_seed(3))
    check_batch(a, 6, 16)
    assert torch.equal(a.x0, b.x0) and torch.equal(a.kp2d, b.kp2d) and a.synthetic.all()
    own = TrainingData(cfg, seed=3).batch()                             # its own generator, same seed
    assert torch.equal(own.x0, a.x0) and not torch.equal(data.batch().x0, a.x0)


def test_bvh_and_mixed_batches(bvh_dir):
    cfg = DataConfig(frames=16, batch_size=8, bvh_dir=bvh_dir, holdout=("05_03",))
    data = TrainingData(cfg, seed=0)
    assert data.synthetic_fraction == 0.5 and len(data.windows) < 200  # only 05_01 is trained on
    b = data.batch(torch.Generator().manual_seed(0))
    check_batch(b, 8, 16)
    assert b.synthetic.sum() == 4
    only_bvh = TrainingData(replace(cfg, synthetic_fraction=0.0), seed=0).batch()
    check_batch(only_bvh, 8, 16)
    assert not only_bvh.synthetic.any()
    val = validation_batches(replace(cfg, batch_size=4), 6, seed=0)
    assert set(val) == {"synthetic", "bvh"} and [v.x0.shape[0] for v in val["bvh"]] == [4, 2]
    again = validation_batches(replace(cfg, batch_size=4), 6, seed=0)
    assert torch.equal(val["bvh"][0].x0, again["bvh"][0].x0) and torch.equal(val["synthetic"][1].kp2d,
                                                                          again["synthetic"][1].kp2d)
    with pytest.raises(ValueError, match="holdout"):
        TrainingData(replace(cfg, holdout=("nope",)))


def test_validation_differs_from_training():
    cfg = DataConfig(frames=16, batch_size=4)
    val = validation_batches(cfg, 4, seed=0)
    assert list(val) == ["synthetic"]
    train = TrainingData(cfg, seed=0).batch()
    assert not torch.allclose(val["synthetic"][0].x0, train.x0)


def test_worker_batches_match_sequential_and_resume(bvh_dir):
    cfg = DataConfig(frames=16, batch_size=4, bvh_dir=bvh_dir, synthetic_fraction=0.0)   # cheap windows
    seq = TrainingData(cfg, seed=9)
    expect = [seq.batch().x0 for _ in range(3)]
    data = TrainingData(cfg, seed=9)
    it = data.batches(workers=1)
    got = [next(it).x0 for _ in range(2)]
    state = data.get_state()                                          # after 2 consumed batches
    it.close()
    assert all(torch.equal(a, b) for a, b in zip(expect, got))
    resumed = TrainingData(cfg, seed=0)
    resumed.set_state(state)
    assert torch.equal(resumed.batch().x0, expect[2])
    assert torch.equal(next(TrainingData(cfg, seed=9).batches(workers=0)).x0, expect[0])


def test_synthetic_pool_batches():
    cfg = DataConfig(frames=16, batch_size=4, synthetic_pool=6)
    a, b = TrainingData(cfg, seed=2), TrainingData(cfg, seed=2)
    x = a.batch()
    check_batch(x, 4, 16)
    assert x.synthetic.all() and torch.equal(x.x0, b.batch().x0)


def test_source_marker_residuals_reproduce_the_source_markers(bvh_dir):
    """Our markers displaced by the residuals are the source skeleton's, also after a mirror."""
    from seqprior.data import load_clips
    from seqprior.keypoint_formats import CANONICAL, marker_positions
    from seqprior.mocap_markers import source_keypoints
    from seqprior.bvh import read_bvh, retarget
    motion, info = retarget(read_bvh(Path(bvh_dir) / "05_01.bvh"), 30.0)
    res = load_clips(bvh_dir, 30.0)["05_01"][1]
    assert res.shape == (motion.frames, 25, 3) and 0.005 < float(res.norm(dim=-1).mean()) < 0.1
    src = source_keypoints(info["source_positions"], info["source_names"], "body25", info["source_rotations"])
    M = torch.tensor([-1.0, 1.0, 1.0])
    cases = ((motion, res, src.float()),
             (mirror_motion(motion), res[:, list(CANONICAL.flip)] * M, src.float()[:, list(CANONICAL.flip)] * M))
    scale = motion.scales[:, :1].expand(-1, motion.frames)[0]
    for m, r, expect in cases:
        pos, glob = m.fk()
        ours = marker_positions(pos[0], glob[0], CANONICAL, scale)
        moved = ours + (glob[0][:, list(CANONICAL.joints)] @ r[..., None])[..., 0]
        assert (moved - expect).norm(dim=-1).max() < 1e-4 < (ours - expect).norm(dim=-1).max()


def test_source_markers_move_only_the_bvh_windows(bvh_dir):
    """The same draws with and without source markers: synthetic rows identical, BVH rows' clean 2D
    a few pixels off (the source's proportions), everything else the same."""
    cfg = DataConfig(frames=16, batch_size=8, bvh_dir=bvh_dir, mirror_prob=0.5)
    a = TrainingData(cfg, seed=4).batch()
    b = TrainingData(replace(cfg, source_markers=True), seed=4).batch()
    check_batch(b, 8, 16)
    assert torch.equal(a.x0, b.x0)
    syn = a.synthetic
    assert torch.equal(a.kp_clean[syn], b.kp_clean[syn])
    both = (a.kp_clean[~syn][..., 2] > 0) & (b.kp_clean[~syn][..., 2] > 0)
    d = (a.kp_clean[~syn][..., :2] - b.kp_clean[~syn][..., :2]).norm(dim=-1)[both]
    assert 0.5 < float(d.mean()) < 50


def test_write_calibration_is_the_mean_residual(bvh_dir, tmp_path):
    import json
    from seqprior.data import load_clips
    from seqprior.mocap_markers import write_calibration
    out = tmp_path / "calibration.json"
    mean = write_calibration(bvh_dir, exclude=("05_03",), path=out)
    data = json.loads(out.read_text())
    assert data["clips"] == ["05_01"] and len(data["displacement"]) == 25
    expect = load_clips(bvh_dir, 30.0)["05_01"][1].double().mean(0)
    assert torch.allclose(mean, expect) and torch.allclose(torch.tensor(data["displacement"]).double(), expect, atol=1e-5)
    with pytest.raises(ValueError, match="no clip"):
        write_calibration(bvh_dir, exclude=("05_01", "05_03"), path=tmp_path / "none.json")
    assert not (tmp_path / "none.json").exists()


def test_calibrated_formats_agree_on_shared_slots():
    """The shipped calibration moves each slot's marker the same way in every format (so canonical
    conversion still loses nothing), leaves keypoints without a slot, and is a few centimetres."""
    from seqprior.keypoint_formats import CANONICAL, FORMATS, calibrated, load_format
    can = torch.tensor(calibrated(CANONICAL).offsets)
    shift = (can - torch.tensor(CANONICAL.offsets)).norm(dim=-1)
    assert 0.005 < float(shift.mean()) < 0.06 and float(shift.max()) < 0.15
    for name in FORMATS:
        fmt, cal = load_format(name), calibrated(load_format(name))
        for k, s in enumerate(fmt.slots):
            if s < 0:
                assert cal.offsets[k] == fmt.offsets[k]
            elif fmt.offsets[k] == CANONICAL.offsets[s] and fmt.joints[k] == CANONICAL.joints[s]:
                assert torch.allclose(torch.tensor(cal.offsets[k]), can[s])


def test_convention_shifts_put_the_markers_on_their_joints_in_any_pose():
    """Each group's full shift moves its markers onto the joints they may sit on, in a random pose
    (the shift rides in the marker's joint frame), and moves no other marker."""
    from seqprior.keypoint_formats import CANONICAL, CONVENTION_GROUPS, convention_shifts, marker_positions
    from seqprior.skeleton import JOINT_NAMES
    pos, glob = replace(long_clip(T=5), scales=torch.ones(1, 4)).fk()    # our proportions: the shifts' own
    pos, glob = pos[0].double(), glob[0].double()                        # (5, 22, 3), (5, 22, 3, 3)
    ours = marker_positions(pos, glob, CANONICAL)
    shifts = convention_shifts().double()
    for g, group in enumerate(CONVENTION_GROUPS):
        moved = marker_positions(pos, glob, CANONICAL, residual=shifts[g])
        inside = [CANONICAL.names.index(n) for n, _ in group]
        joints = [JOINT_NAMES.index(j) for _, j in group]
        assert torch.allclose(moved[:, inside], pos[:, joints], atol=1e-6)
        assert float((moved[:, inside] - ours[:, inside]).norm(dim=-1).min()) > 0.01
        outside = [k for k in range(len(CANONICAL.names)) if k not in inside]
        assert torch.equal(moved[:, outside], ours[:, outside])


def test_convention_residual_moves_groups_part_way_and_is_off_by_default():
    from seqprior.data import convention_residual
    from seqprior.keypoint_formats import convention_shifts
    g = torch.Generator().manual_seed(0)
    r = convention_residual(400, 0.5, 0.0, g)[:, 0]                     # (400, 25, 3)
    shifts = convention_shifts()
    # every window's residual is a combination of the group shifts with weights in [0, 1]
    t = torch.linalg.lstsq(shifts.flatten(1).T, r.flatten(1).T).solution.T        # (400, G)
    assert torch.allclose(torch.einsum("ng,gkc->nkc", t, shifts), r, atol=1e-6)
    assert (t > -1e-5).all() and (t < 1 + 1e-5).all()
    off = (t.abs() < 1e-6).float().mean(0)                             # about half of each group unmoved
    assert ((off > 0.4) & (off < 0.6)).all()
    jit = convention_residual(400, 0.0, 0.01, g)
    assert abs(float(jit.std()) - 0.01) < 0.001
    cfg = DataConfig(frames=16, batch_size=4)
    a = TrainingData(cfg, seed=2).batch()
    b = TrainingData(replace(cfg, marker_convention_prob=1.0), seed=2).batch()
    assert torch.equal(a.x0, b.x0) and not torch.equal(a.kp_clean, b.kp_clean)


def test_benchmark_keypoints_on_joints_sit_on_the_source_joints(bvh_dir):
    """``bench --keypoints joints``: the hip, heel and toe keypoints on the source's hip, ankle and toe
    joints (ours sit a few centimetres off them); the others where they were."""
    from seqprior.bench import keypoint_shift
    from seqprior.bvh import bvh_forward_kinematics, read_bvh
    from seqprior.keypoint_formats import CANONICAL
    from seqprior.mocap_markers import source_keypoints
    clip = read_bvh(Path(bvh_dir) / "05_01.bvh")
    pos, glob = bvh_forward_kinematics(clip)
    pos, glob = pos[::20], glob[::20]
    ours = source_keypoints(pos, clip.names, "body25", glob)
    moved = source_keypoints(pos, clip.names, "body25", glob, keypoint_shift(True))
    on = {"RHip": "RightUpLeg", "LHip": "LeftUpLeg", "RHeel": "RightFoot", "LHeel": "LeftFoot",
          "RBigToe": "RightToeBase", "LSmallToe": "LeftToeBase"}
    for name, joint in on.items():
        k, j = CANONICAL.names.index(name), clip.names.index(joint)
        assert float((moved[:, k] - pos[:, j]).norm(dim=-1).max()) < 1e-5
        assert float((ours[:, k] - pos[:, j]).norm(dim=-1).min()) > 0.03
    same = [CANONICAL.names.index(n) for n in ("Nose", "RShoulder", "LWrist", "RKnee", "LAnkle")]
    assert torch.equal(moved[:, same], ours[:, same]) and keypoint_shift(False) is None


def test_benchmark_cases_in_another_keypoint_format(bvh_dir):
    """``bench --format``: the clip's markers, the case's keypoints and which limb joints count as hidden
    all in that format (MediaPipe-33 here: its own 33 keypoints, no neck or mid-hip)."""
    from seqprior import bench
    path = Path(bvh_dir) / "05_01.bvh"
    ours = bench.bvh_clip(path, 1.0, torch.Generator().manual_seed(0))
    mp = bench.bvh_clip(path, 1.0, torch.Generator().manual_seed(0), fmt_name="mediapipe33")
    assert ours.markers.shape[1] == 25 and mp.markers.shape[1] == 33 and mp.keypoint_format == "mediapipe33"
    assert mp.limbs.shape == ours.limbs.shape and mp.ground_y == ours.ground_y   # the camera is fitted to the markers
    case = bench.make_case(mp, "legs_hidden", 0)
    assert case.kp.format == "mediapipe33" and case.kp.data.shape[2] == 33
    T = case.kp.frames
    knees = [i for i, n in enumerate(bench.LIMB_JOINTS) if "knee" in n]
    assert case.hidden[int(0.5 * T), knees].all() and not case.hidden[0].any()
    assert bench.parse_args(["--format", "mediapipe33"]).format == "mediapipe33"
