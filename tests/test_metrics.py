import math

import numpy as np
import pytest
import torch

from seqprior import metrics
from seqprior.ground import estimate_ground, foot_clearance, foot_contacts, masked_quantile
from seqprior.rotations import axis_angle_to_matrix


def _random_rotation(rng) -> np.ndarray:
    aa = torch.from_numpy(rng.normal(size=3))
    return axis_angle_to_matrix(aa).numpy()


@pytest.fixture
def clip():
    rng = np.random.default_rng(0)
    return rng.normal(size=(12, 22, 3)) * 0.4, rng


def test_procrustes_recovers_known_similarity(clip):
    X, rng = clip
    R, s, t = _random_rotation(rng), 1.7, np.array([0.3, -2.0, 5.0])
    Y = s * X[0] @ R.T + t
    s2, R2, t2 = metrics.similarity_procrustes(X[0], Y)
    assert abs(s2 - s) < 1e-9
    np.testing.assert_allclose(R2, R, atol=1e-9)
    np.testing.assert_allclose(t2, t, atol=1e-9)
    assert abs(np.linalg.det(R2) - 1) < 1e-9


def test_procrustes_never_reflects(clip):
    X, _ = clip
    Y = X[0] * np.array([-1.0, 1.0, 1.0])          # a mirror image: best proper rotation only
    _, R, _ = metrics.similarity_procrustes(X[0], Y)
    assert np.linalg.det(R) > 0


def test_similarity_copy_has_zero_pa_and_wa_error(clip):
    X, rng = clip
    R, s, t = _random_rotation(rng), 0.6, np.array([1.0, 2.0, 3.0])
    Y = s * X @ R.T + t
    assert metrics.pa_mpjpe(Y, X) < 1e-6
    assert metrics.wa_mpjpe(Y, X) < 1e-6
    assert metrics.accel_error(Y, X) < 1e-6
    # per-frame different transforms: PA still ~0, WA is not
    Z = np.stack([_random_rotation(rng) @ x.T for x in X]).transpose(0, 2, 1)
    assert metrics.pa_mpjpe(Z, X) < 1e-6
    assert metrics.wa_mpjpe(Z, X) > 50


def test_known_offset_gives_known_error(clip):
    X, _ = clip
    Y = X.copy()
    Y[:, 3] += np.array([0.0, 0.0, 0.05])          # one joint 50 mm off in every frame
    err = metrics.pa_errors(Y, X)
    assert err.shape == (12, 22)
    # least squares: the aligned squared error can only be below the unaligned 0.05^2 per frame
    assert ((err ** 2).sum(-1) <= 0.05 ** 2 + 1e-12).all()
    shifted = X + np.array([0.03, 0.0, -0.04])
    assert abs(metrics.mpjpe(shifted, X) - 50.0) < 1e-9
    assert metrics.pa_mpjpe(shifted, X) < 1e-6 and metrics.wa_mpjpe(shifted, X) < 1e-6
    assert abs(metrics.wa_mpjpe(X, X) - 0.0) < 1e-9
    mask = np.zeros((12, 22), bool)
    mask[:, 3] = True
    assert 25 < metrics.mpjpe_on(Y, X, mask) < 50
    assert math.isnan(metrics.mpjpe_on(Y, X, np.zeros_like(mask)))


def test_accel_error_of_a_jitter():
    T = 20
    gt = np.zeros((T, 4, 3))
    gt[..., 0] = np.linspace(0, 1, T)[:, None] + np.arange(4) * 0.3    # constant velocity: zero accel
    pred = gt.copy()
    pred[10, :, 1] += 0.01                        # a 10 mm blip in one frame: accel error 10, 20, 10 mm
    # align excluded by a large, rigid clip? the blip moves the alignment very little
    assert abs(metrics.accel_error(pred, gt) - 40 / (T - 2)) < 0.5


def test_foot_skating_and_penetration():
    T, fps = 31, 30.0
    feet = np.zeros((T, 4, 3))
    feet[..., 1] = 0.02
    feet[:, 0, 0] = np.linspace(0, 0.1, T)        # one foot slides 0.1 m in 1 s: 0.1 m/s while in contact
    contacts = np.ones((T, 4), bool)
    assert abs(metrics.foot_skating(feet, fps, contacts) - 0.1 / 4) < 1e-9
    contacts[:, 1:] = False
    assert abs(metrics.foot_skating(feet, fps, contacts) - 0.1) < 1e-9
    assert abs(metrics.foot_skating(feet, fps) - 0.1 / 4) < 1e-9      # contacts from height: all on
    feet[:, :, 1] = -0.01
    assert abs(metrics.ground_penetration(feet, 0.02) - 30.0) < 1e-9
    assert metrics.ground_penetration(feet + np.array([0, 1.0, 0])) == 0.0


def test_ground_estimate_and_contacts():
    torch.manual_seed(0)
    B, T = 2, 40
    joints = torch.randn(B, T, 22, 3) * 0.002
    clear = foot_clearance()
    joints[..., [7, 10, 8, 11], 1] = clear - 0.7                          # feet flat on y = -0.7
    joints[1, ::2, [7, 10], 1] += 0.3                                     # left foot lifted half the time
    ground = estimate_ground(joints)
    assert torch.allclose(ground, torch.full((B,), -0.7), atol=0.03)
    contacts = foot_contacts(joints[..., [7, 10, 8, 11], :] + torch.tensor([0, 0.7, 0]), 30.0, floor=clear)
    assert contacts[0].all() and not contacts[1, ::2, :2].any()
    assert torch.allclose(estimate_ground(joints, contacts), ground, atol=0.03)
    q = masked_quantile(torch.tensor([[1.0, 5.0, 3.0]]), torch.tensor([[True, False, True]]), 1.0)
    assert q.item() == 3.0


def test_evaluate_case_scores_a_perfect_method():
    from dataclasses import replace

    from seqprior import bench
    from seqprior.camera import Camera
    from seqprior.ground import CONTACT_JOINTS
    from seqprior.motion import Motion
    from seqprior.rotations import yaw_matrix

    T = 12
    rot = torch.eye(3).repeat(1, T, 22, 1, 1)
    rot[:, :, 0] = yaw_matrix(torch.linspace(0, 0.5, T))
    root = torch.stack([torch.linspace(0, 0.3, T), torch.full((T,), 0.93), torch.zeros(T)], -1)[None]
    world = Motion(root, rot, torch.ones(1, T, 4))
    pos = world.fk()[0][0]
    cam = Camera.from_image(1920, 1080, 2400.0)
    gv = pos + torch.tensor([0.0, -1.3, 5.0])                   # camera 1.3 m up, 5 m back
    clip = bench.Clip("toy", gv[:, :1].expand(T, 25, 3), gv[:, bench.LIMB_IDS],
                      gv[:, CONTACT_JOINTS], cam, -1.3)
    case = bench.make_case(clip, "legs_hidden", 0)
    rows = bench.evaluate_case(lambda kp, c: replace(world), case)
    assert rows["pa_mpjpe"] < 1e-3 and rows["wa_mpjpe"] < 1e-3 and rows["hidden_mpjpe"] < 1e-3
    assert rows["failed_frames"] == 0 and rows["sec_per_sec"] >= 0
    broken = Motion(root.clone(), rot.clone(), torch.ones(1, T, 4))
    broken.root_pos[0, 3] = float("nan")
    assert bench.evaluate_case(lambda kp, c: broken, case)["failed_frames"] == 1


@pytest.mark.parametrize("argv", [["--steps-list", "0,5"], ["--steps-list", "x"], ["--fps", "0"],
                                  ["--bvh", "no/such/dir"], ["--checkpoint", "no/such.pt"],
                                  ["--scenarios", "clean,rain"],
                                  ["--methods", "prior,magic"], ["--max-seconds", "0"], ["--threads", "0"],
                                  ["--out", "/proc/bench_out"], ["--out", __file__], ["--format", "openpose"]])
def test_bench_refuses_bad_arguments(argv, capsys):
    from seqprior import bench
    with pytest.raises(SystemExit) as e:
        bench.parse_args(argv)
    assert e.value.code == 2 and "error:" in capsys.readouterr().err


def test_bench_clips_matching_nothing_exit_2_before_any_work(tmp_path, capsys):
    from seqprior import bench
    folder = tmp_path / "bvh"
    folder.mkdir()
    (folder / "walk.bvh").write_text("HIERARCHY\n")
    assert bench.main(["--bvh", str(folder), "--clips", "run", "--methods", "fit", "--synthetic", "0",
                       "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "--clips 'run' matches none of the 1 clips" in err and not (tmp_path / "out").exists()
