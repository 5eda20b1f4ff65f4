"""seqprior-infer end to end: every output kind, the USD contract read back through UsdSkel, and bad
input (one line, exit 2, no output file)."""
import json

import numpy as np
import torch
import pytest

from infer.cli import main
from seqprior.keypoints import write_openpose_folder
from seqprior.prior import DEFAULT_CHECKPOINT
from seqprior.skeleton import JOINT_NAMES
from seqprior.usd_export import read_usd_joint_names, read_usd_joints
from test_prior import _keypoints


@pytest.fixture()
def openpose_dir(tmp_path):
    kp, cam = _keypoints(20)
    kp.data[:, 7:9] = 0                                   # two frames without detection
    folder = tmp_path / "clip"
    write_openpose_folder(folder, kp, {"width": cam.width, "height": cam.height, "focal": cam.focal})
    return folder


def test_usd_and_npz_outputs_agree(openpose_dir, tmp_path, tiny_checkpoint):
    usd, npz = tmp_path / "out.usda", tmp_path / "out.npz"
    args = ["--checkpoint", str(tiny_checkpoint), "--steps", "2", "--device", "cpu"]
    assert main([str(openpose_dir), "-o", str(usd), *args]) == 0
    assert main([str(openpose_dir), "-o", str(npz), *args]) == 0
    joints = read_usd_joints(usd)
    assert joints.shape == (1, 20, 22, 3) and np.isfinite(joints).all()
    assert [n.split("/")[-1] for n in read_usd_joint_names(usd)] == list(JOINT_NAMES)
    saved = np.load(npz)
    assert np.allclose(saved["joints"], joints, atol=1e-4)          # same seed: same motion
    assert saved["present"].shape == (1, 20) and saved["present"].all()   # empty frames inside the track
    from pxr import Usd, UsdGeom
    stage = Usd.Stage.Open(str(usd))
    assert UsdGeom.GetStageUpAxis(stage) == "Y" and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetTimeCodesPerSecond() == 30 and stage.GetEndTimeCode() == 19
    assert stage.GetPrimAtPath("/World/Camera").IsA(UsdGeom.Camera)


def test_bvh_output_holds_the_same_joints(openpose_dir, tmp_path, tiny_checkpoint, capsys):
    from seqprior.bvh import bvh_forward_kinematics, read_bvh
    args = ["--checkpoint", str(tiny_checkpoint), "--steps", "2", "--device", "cpu"]
    assert main([str(openpose_dir), "-o", str(tmp_path / "out.npz"), *args]) == 0
    assert main([str(openpose_dir), "-o", str(tmp_path / "out.bvh"), *args]) == 0
    assert capsys.readouterr().out.strip().splitlines()[-1].startswith(f"wrote {tmp_path / 'out.bvh'}: 1 person")
    clip = read_bvh(tmp_path / "out.bvh", skip_first_frame=False)
    pos = bvh_forward_kinematics(clip, unit_scale=0.01)[0][:, [clip.names.index(n) for n in JOINT_NAMES]]
    assert np.allclose(pos.numpy(), np.load(tmp_path / "out.npz")["joints"][0], atol=1e-4)


def test_fit_method_and_preview(openpose_dir, tmp_path):
    out, png = tmp_path / "fit.json", tmp_path / "preview.png"
    assert main([str(openpose_dir), "-o", str(out), "--method", "fit", "--preview", str(png)]) == 0
    doc = json.loads(out.read_text())
    assert np.asarray(doc["joints"]).shape == (1, 20, 22, 3)
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("problem", ["missing", "empty", "truncated", "bad_suffix", "no_size", "bad_steps",
                                     "bad_preview", "bad_pitch", "bad_size", "out_is_folder", "mp4_no_writer",
                                     "fps_inf", "focal_nan", "seed_too_big", "out_unwritable", "preview_fails"])
def test_bad_input_exit_2_one_line_no_output(problem, openpose_dir, tmp_path, capsys, tiny_checkpoint, monkeypatch):
    inp, out = openpose_dir, tmp_path / "out.usda"
    extra = []
    if problem == "missing":
        inp = tmp_path / "nope"
    elif problem == "empty":
        inp = tmp_path / "empty"
        inp.mkdir()
    elif problem == "truncated":
        f = sorted(inp.glob("*_keypoints.json"))[3]
        f.write_text(f.read_text()[:40])
    elif problem == "bad_suffix":
        out = tmp_path / "out.txt"
    elif problem == "no_size":
        (inp / "camera.json").unlink()
    elif problem == "bad_steps":
        extra = ["--steps", "0"]
    elif problem == "bad_pitch":
        extra = ["--pitch", "down"]
    elif problem == "fps_inf":
        extra = ["--fps", "inf"]
    elif problem == "focal_nan":
        extra = ["--focal", "nan"]
    elif problem == "out_unwritable":               # found before any work
        import seqprior.files

        def refuse(**kw):
            raise PermissionError(13, "Permission denied")
        monkeypatch.setattr(seqprior.files.tempfile, "TemporaryFile", refuse)
    elif problem == "preview_fails":                # after the USD was written: it goes too
        import seqprior.inference as inf

        def full(*a, **kw):
            raise OSError(28, "No space left on device")
        monkeypatch.setattr(inf, "write_preview", full)
        extra = ["--preview", str(tmp_path / "preview.png")]
    elif problem == "seed_too_big":
        extra = ["--seed", str(2**64)]
    elif problem == "bad_preview":
        extra = ["--preview", str(tmp_path / "preview.bmp")]
    elif problem == "bad_size":                    # the flag's own fault, not a missing camera.json
        extra = ["--image-size", "0", "1080"]
    elif problem == "out_is_folder":
        out = tmp_path / "taken.usda"
        out.mkdir()
    elif problem == "mp4_no_writer":                # found before any work: neither file is written
        import seqprior.render as rd
        monkeypatch.setattr(rd, "MP4_MODULES", ("imageio", "no_such_module_seqprior"))
        extra = ["--preview", str(tmp_path / "preview.mp4")]
    code = main([str(inp), "-o", str(out), "--checkpoint", str(tiny_checkpoint), *extra])
    err = capsys.readouterr().err.strip()
    if problem == "preview_fails":                  # after the work: the progress line came first
        err = err.splitlines()[-1]
    assert code == 2 and len(err.splitlines()) == 1 and err.startswith("seqprior-infer: error:")
    if problem == "bad_size":
        assert "--image-size must be positive" in err, err
    if problem in ("fps_inf", "focal_nan", "seed_too_big"):
        assert {"fps_inf": "--fps", "focal_nan": "--focal", "seed_too_big": "seed must be between"}[problem] in err, err
    if problem in ("out_unwritable", "preview_fails"):
        assert ("cannot write" if problem == "out_unwritable" else "No space left") in err, err
    if problem == "out_is_folder":
        assert "is a folder" in err and out.is_dir() and not list(out.iterdir()), err
    else:
        assert not out.exists()
    if problem == "mp4_no_writer":
        assert "imageio" in err and not (tmp_path / "preview.mp4").exists(), err
    assert not list(tmp_path.glob(".*tmp*"))


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no shipped checkpoint")
def test_main_job_on_shipped_example(tmp_path):
    from seqprior.skeleton import ASSETS
    example = ASSETS / "examples" / "walk_legs_hidden"
    out = tmp_path / "walk.usda"
    assert main([str(example), "-o", str(out), "--device", "cpu"]) == 0
    joints = read_usd_joints(out)
    gt = np.load(example / "ground_truth.npz")
    assert joints.shape[:2] == (1, gt["joints"].shape[0])
    feet = joints[0][:, [7, 8, 10, 11], 1]
    assert feet.min() > -0.05                              # ground at y = 0, nothing far below it


@pytest.mark.skipif(not DEFAULT_CHECKPOINT.exists(), reason="no shipped checkpoint")
def test_last_line_counts_the_frames_read_as_left_right_swaps(tmp_path, capsys):
    import shutil
    from seqprior.keypoint_formats import load_format
    from seqprior.skeleton import ASSETS
    flip = load_format("body25").flip
    swapped = tmp_path / "swapped"
    shutil.copytree(ASSETS / "examples" / "walk_clean", swapped)
    for f in sorted(swapped.glob("*_keypoints.json"))[50:54]:             # four frames swapped whole
        doc = json.loads(f.read_text())
        k = np.asarray(doc["people"][0]["pose_keypoints_2d"]).reshape(25, 3)
        doc["people"][0]["pose_keypoints_2d"] = k[list(flip)].ravel().tolist()
        f.write_text(json.dumps(doc))
    note = "; 4 frame(s) of the 2D read with left and right swapped"
    for folder, said in ((ASSETS / "examples" / "walk_clean", ""), (swapped, note)):
        assert main([str(folder), "-o", str(tmp_path / "out.npz"), "--device", "cpu"]) == 0
        last = capsys.readouterr().out.strip().splitlines()[-1]
        assert last.endswith("level camera" + said), last


def test_console_entry_exits_with_its_outputs_whole(openpose_dir, tmp_path, tiny_checkpoint):
    """``run`` ends the process without the interpreter's teardown: the USD and the last line must be
    complete by then, and bad input still exits 2 with its one line."""
    import subprocess
    import sys
    out = tmp_path / "out.usda"
    cmd = [sys.executable, "-m", "infer.cli", str(openpose_dir), "-o", str(out), "--checkpoint",
           str(tiny_checkpoint), "--steps", "2", "--device", "cpu"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip().startswith(f"wrote {out}")
    assert read_usd_joints(out).shape == (1, 20, 22, 3)
    bad = subprocess.run(cmd[:3] + [str(tmp_path / "nope")] + cmd[4:], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 2 and bad.stderr.strip().startswith("seqprior-infer: error:")
    assert len(bad.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("method", ["prior", "fit"])
def test_progress_line_counts_every_step(method, openpose_dir, tmp_path, capsys, tiny_checkpoint):
    from seqprior.inference import step_count
    out = tmp_path / "out.npz"
    assert main([str(openpose_dir), "-o", str(out), "--method", method, "--checkpoint", str(tiny_checkpoint),
                 "--steps", "2"]) == 0
    total = step_count(method, 2)
    assert total > 100
    lines = capsys.readouterr().err.strip().splitlines()          # not a terminal: whole lines
    assert lines[-1].startswith(f"{method} {total}/{total} (100%)"), lines


def test_help_states_the_reconstruction_default_steps(capsys):
    from infer.cli import parse_args
    from seqprior.reconstruct import ReconstructConfig
    with pytest.raises(SystemExit):
        parse_args(["--help"])                            # the CLI writes the default out, not imported
    assert f"(default: {ReconstructConfig().steps}, ReconstructConfig.steps)" in " ".join(capsys.readouterr().out.split())


def test_keypoints_outside_the_image_are_named_in_the_note():
    from seqprior.inference import outside_image_note
    from seqprior.keypoints import Keypoints
    data = torch.zeros(1, 4, 25, 3)
    data[..., 2] = 0.9
    data[..., 0], data[..., 1] = 1500.0, 500.0             # inside 1920 x 1080
    kp = Keypoints(data, "body25", 30.0)
    assert outside_image_note(kp, 1920, 1080) == ""
    note = outside_image_note(kp, 1080, 1920)              # width and height swapped
    assert "100 % of the keypoints lie outside the 1080x1920 image" in note
    data[0, 0, 0, :2] = 5000.0                             # one stray keypoint of 100: not worth a word
    assert outside_image_note(kp, 1920, 1080) == ""


def test_version(capsys):
    import seqprior
    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"seqprior-infer {seqprior.__version__}"
    assert seqprior.__version__ != "unknown"                  # the suite runs on an installed package


def test_image_size_flag_reads_normalised_coordinates(openpose_dir, tmp_path, tiny_checkpoint, capsys):
    """Normalised 2D without a camera.json: --image-size gives the size (it was not passed to the reader)."""
    cam = json.loads((openpose_dir / "camera.json").read_text())
    (openpose_dir / "camera.json").unlink()
    for f in openpose_dir.glob("*_keypoints.json"):
        doc = json.loads(f.read_text())
        for p in doc["people"]:
            v = np.asarray(p["pose_keypoints_2d"], dtype=float).reshape(-1, 3)
            v[:, :2] /= [cam["width"], cam["height"]]
            p["pose_keypoints_2d"] = v.reshape(-1).tolist()
        f.write_text(json.dumps(doc))
    args = [str(openpose_dir), "-o", str(tmp_path / "o.npz"), "--checkpoint", str(tiny_checkpoint), "--steps", "1"]
    assert main(args) == 2 and "image size is unknown" in capsys.readouterr().err
    assert main([*args, "--image-size", str(cam["width"]), str(cam["height"]), "--focal", str(cam["focal"])]) == 0
