"""The Prior API: deterministic sampling, inpainting keeps what is known, reconstruction of any length."""
from dataclasses import replace

import pytest
import torch

from seqprior import Camera, Prior
from seqprior.keypoints import Keypoints
from seqprior.observations import CameraBatch, project_markers
from seqprior.keypoint_formats import load_format
from seqprior.reconstruct import ReconstructConfig
from seqprior.synthetic import SyntheticConfig, generate


def test_sample_is_deterministic_and_spans_windows(tiny_checkpoint):
    prior = Prior.load(tiny_checkpoint)
    a = prior.sample(frames=40, n=2, seed=0, steps=3)    # 40 frames > the tiny 16-frame window
    b = prior.sample(frames=40, n=2, seed=0, steps=3)
    c = prior.sample(frames=40, n=2, seed=1, steps=3)
    assert a.joint_positions().shape == (2, 40, 22, 3)
    assert torch.equal(a.features(), b.features()) and not torch.equal(a.features(), c.features())
    assert torch.isfinite(a.features()).all()


def test_inpaint_keeps_known_frames_and_joints(tiny_checkpoint):
    prior = Prior.load(tiny_checkpoint)
    motion = generate(1, SyntheticConfig(frames=30), torch.Generator().manual_seed(0))[0]
    known = torch.zeros(30, dtype=torch.bool)
    known[:5] = known[-5:] = True
    out = prior.inpaint(motion, known, seed=0, steps=3)
    assert torch.allclose(out.joint_positions()[known], motion.joint_positions()[known], atol=1e-4)
    joints = torch.zeros(30, 22, dtype=torch.bool)
    joints[:, 0] = True                                   # pin the root trajectory and orientation
    out = prior.inpaint(motion, joints, seed=0, steps=3)
    assert torch.allclose(out.root_pos, motion.root_pos, atol=1e-5)


def test_api_refuses_empty_requests_and_zero_steps(tiny_checkpoint):
    prior = Prior.load(tiny_checkpoint)
    for kw in (dict(frames=0), dict(n=0), dict(steps=0)):
        with pytest.raises(ValueError, match="at least 1"):
            prior.sample(**{"frames": 10, **kw})
    motion = prior.sample(frames=10, steps=1)
    with pytest.raises(ValueError, match="steps must be at least 1"):
        prior.inpaint(motion, torch.ones(10, dtype=torch.bool), steps=0)
    kp, cam = _keypoints(10)
    with pytest.raises(ValueError, match="steps must be at least 1"):
        prior.reconstruct(kp, cam, steps=0)


def test_seed_or_generator_and_mask_as_array(tiny_checkpoint):
    """A torch.Generator goes through the API in place of a seed (the same draws as that seed); a
    float seed is refused; an inpainting mask may be a numpy array."""
    import numpy as np
    prior = Prior.load(tiny_checkpoint)
    a = prior.sample(frames=20, seed=torch.Generator().manual_seed(4), steps=2)
    assert torch.equal(a.features(), prior.sample(frames=20, seed=4, steps=2).features())
    kp, cam = _keypoints(20)
    drawn = ReconstructConfig(sample_noise=1.0)                  # the default starts from no noise at all
    x = prior.reconstruct(kp, cam, steps=2, seed=torch.Generator().manual_seed(2), cfg=drawn).features()
    assert torch.equal(x, prior.reconstruct(kp, cam, steps=2, seed=2, cfg=drawn).features())
    with pytest.raises(ValueError, match="seed must be an int"):
        prior.sample(frames=20, seed=1.5)
    known = np.zeros(20, dtype=bool)
    known[:4] = True
    out = prior.inpaint(a, known, seed=torch.Generator().manual_seed(0), steps=2)
    assert torch.allclose(out.joint_positions()[:4], a.joint_positions()[:4], atol=1e-4)


def test_reconstruction_is_the_priors_one_answer_unless_asked_to_draw(tiny_checkpoint):
    """By default the sampler starts from no noise: the seed does not change the reconstruction; with
    ``sample_noise`` it draws, and several hypotheses need that."""
    prior = Prior.load(tiny_checkpoint)
    kp, cam = _keypoints(20)
    fast = ReconstructConfig(refine_root_iters=5, refine_iters=5)
    run = lambda seed, cfg: prior.reconstruct(kp, cam, steps=2, seed=seed, cfg=cfg).features()  # noqa: E731
    assert torch.equal(run(0, fast), run(1, fast))
    drawn = replace(fast, sample_noise=1.0)
    assert not torch.allclose(run(0, drawn), run(1, drawn))
    with pytest.raises(ValueError, match="hypotheses > 1 needs sample_noise"):
        run(0, replace(fast, hypotheses=2))


def _keypoints(frames: int, persons: int = 1):
    motion = generate(persons, SyntheticConfig(frames=max(frames, 16)), torch.Generator().manual_seed(1))[0]
    motion = motion[:] if frames >= 16 else type(motion)(motion.root_pos[:, :frames], motion.rot[:, :frames],
                                                         motion.contacts[:, :frames], motion.scales, motion.fps)
    cam = Camera.from_image(1280, 720, focal=1000)
    shift = torch.tensor([0.0, -1.3, 5.0])                # camera 1.3 m up, 5 m back
    gv = type(motion)(motion.root_pos - motion.root_pos.mean(1, keepdim=True) * torch.tensor([1, 0, 1.0]) + shift,
                      motion.rot, motion.contacts, motion.scales, motion.fps)
    kp = project_markers(gv, CameraBatch.from_cameras([cam] * persons), load_format("body25"))
    return Keypoints(kp.float(), "body25", 30.0, 1280, 720, "test"), cam


@pytest.mark.parametrize("relinearise", [0, 16])
def test_reconstruct_any_length_and_empty_frames(tiny_checkpoint, relinearise):
    prior = Prior.load(tiny_checkpoint)
    cfg = ReconstructConfig(refine_relinearise=relinearise)
    for frames in (1, 37):
        kp, cam = _keypoints(frames, persons=2)
        kp.data[:, frames // 2] = 0                       # a frame without detection
        out = prior.reconstruct(kp, cam, steps=2, seed=0, cfg=cfg)
        assert out.batch == 2 and out.frames == frames
        assert torch.isfinite(out.joint_positions()).all()
        assert out.camera_height is not None and out.camera_height > 0


def test_reconstruction_keeps_a_long_empty_run_on_the_line_between_its_neighbours(tiny_checkpoint):
    prior = Prior.load(tiny_checkpoint)
    kp, cam = _keypoints(40)
    kp.data[:, 15:27] = 0                                  # 12 frames without any detection
    out = prior.reconstruct(kp, cam, steps=2, seed=0, cfg=ReconstructConfig(refine_iters=20))
    a, b = out.root_pos[0, 14], out.root_pos[0, 27]
    w = torch.arange(1, 13, dtype=a.dtype)[:, None] / 13
    assert torch.allclose(out.root_pos[0, 15:27], a + w * (b - a), atol=1e-5)   # after the refinement too


def test_depth_where_the_hips_are_unseen_is_pulled_towards_the_line_fading_with_distance():
    import math

    from seqprior.reconstruct import pull_depth_where_unseen
    m = generate(1, SyntheticConfig(frames=40), torch.Generator().manual_seed(4))[0]
    root = m.root_pos.double().clone()
    root[..., 2] = 5.0
    root[0, 10:30, 2] = 6.0                                # too far inside the run
    root[0, 35:, 2] = 7.0                                  # and in a run at the clip's end
    m = type(m)(root, m.rot, m.contacts, m.scales, m.fps)
    seen = torch.ones(1, 40, dtype=torch.bool)
    seen[0, 10:30] = False
    seen[0, 35:] = False
    seen[0, 2:6] = False                                   # a short run: left alone
    out = pull_depth_where_unseen(m, seen, min_frames=5, tau=4.0).root_pos
    t = torch.arange(10, 30, dtype=torch.float64)
    w = torch.maximum(torch.exp(-(t - 9) / 4.0), torch.exp(-(30 - t) / 4.0))
    line = math.log(5.0)                                   # both neighbours at 5 m
    assert torch.allclose(out[0, 10:30, 2].log() - line, (1 - w) * (math.log(6.0) - line), atol=1e-9)
    assert torch.allclose(out[0, 10:30, 0] / out[0, 10:30, 2], root[0, 10:30, 0] / 6.0, atol=1e-9)
    assert torch.equal(out[..., 1], root[..., 1])          # heights kept
    w_end = torch.exp(-torch.arange(1, 6, dtype=torch.float64) / 4.0)   # one neighbour, frame 34
    assert torch.allclose(out[0, 35:, 2].log() - line, (1 - w_end) * (math.log(7.0) - line), atol=1e-9)
    assert torch.equal(out[0, seen[0]], root[0, seen[0]])
    assert torch.equal(out[0, 2:6], root[0, 2:6])


def test_the_lower_body_counts_as_seen_with_a_hip_and_a_leg_keypoint():
    from seqprior.keypoint_formats import CANONICAL
    from seqprior.reconstruct import lower_body_seen
    vis = torch.ones(1, 5, 25)
    k = CANONICAL.names.index
    vis[0, 1, [k("MidHip"), k("RHip"), k("LHip")]] = 0                  # hips hidden
    vis[0, 2, [k("RKnee"), k("LKnee"), k("RAnkle"), k("LAnkle")]] = 0   # knees and ankles hidden
    vis[0, 3, [k("RKnee"), k("LKnee"), k("RAnkle")]] = 0                # one ankle left
    vis[0, 4, [k("LHip"), k("MidHip")]] = 0                             # one hip left
    vis[0, :, [k("LHeel"), k("LBigToe")]] = 0                           # feet do not count
    assert lower_body_seen(vis).tolist() == [[True, False, False, True, True]]


def test_empty_frames_get_the_root_between_their_neighbours():
    from seqprior.reconstruct import bridge_empty_frames
    m = generate(2, SyntheticConfig(frames=12), torch.Generator().manual_seed(2))[0]
    seen = torch.ones(2, 12, dtype=torch.bool)
    seen[0, 3:7] = False                                   # track 0: a gap; track 1: seen nowhere
    seen[1] = False
    out = bridge_empty_frames(m, seen)
    a, b = m.root_pos[0, 2], m.root_pos[0, 7]
    w = torch.arange(1, 5, dtype=a.dtype)[:, None] / 5
    assert torch.allclose(out.root_pos[0, 3:7], a + w * (b - a), atol=1e-6)
    assert torch.equal(out.root_pos[0, seen[0]], m.root_pos[0, seen[0]])
    assert torch.equal(out.root_pos[1], m.root_pos[1]) and torch.equal(out.rot, m.rot)
    assert torch.equal(bridge_empty_frames(m, seen, min_frames=5).root_pos, m.root_pos)   # a 4-frame gap: kept


def test_prior_checks_command_refuses_bad_arguments(tmp_path, capsys):
    from seqprior.prior_checks import main
    for argv, words in ((["--n", "0"], "at least 1"), (["--checkpoint", str(tmp_path / "none.pt")], "not found")):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2 and words in capsys.readouterr().err
