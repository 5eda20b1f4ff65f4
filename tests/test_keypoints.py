import json
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from seqprior.camera import Camera
from seqprior.keypoint_formats import (CANONICAL, FORMATS, NUM_CANONICAL, canonical_mask, load_format,
                                       marker_positions, to_canonical)
from seqprior.keypoints import KeypointError, Keypoints, read_keypoints, write_openpose_folder
from seqprior.rotations import axis_rotation
from seqprior.skeleton import JOINT_NAMES, rest_joints

CAM = Camera.from_image(1920, 1080, focal=1500)


def person(T: int, x0: float, vx: float, fmt: str = "body25", size: float = 1.0, depth: float = 4.0) -> np.ndarray:
    """A rest-pose person sliding sideways before CAM. -> (T, K, 3) pixels, confidence 0.9."""
    f = load_format(fmt)
    eye = torch.eye(3).expand(22, 3, 3)
    m = marker_positions(rest_joints() * size, eye, f, scale=torch.tensor(size))          # (K, 3)
    shift = torch.stack([x0 + vx * torch.arange(T), torch.zeros(T), torch.full((T,), depth)], -1)
    uv, _ = CAM.project(m[None] + shift[:, None])
    return torch.cat([uv, torch.full((T, f.num_keypoints, 1), 0.9)], -1).numpy()


def swapping_pair(T: int, fmt: str = "body25") -> tuple[np.ndarray, np.ndarray]:
    """Two people who trade sides halfway through a T-frame clip (a tracker by position would follow the
    sides, not the people). -> (a, b), each (T, K, 3)."""
    left, right = person(T, -0.5, 0.0, fmt), person(T, 0.5, 0.0, fmt)
    k = T // 2
    return np.concatenate([left[:k], right[k:]]), np.concatenate([right[:k], left[k:]])


def kp_of(arr: np.ndarray, fmt: str) -> Keypoints:
    data = torch.as_tensor(arr, dtype=torch.float32)
    return Keypoints(data if data.dim() == 4 else data[None], fmt, 30.0, 1920, 1080, "test")


def write_frames(folder, frames: list[list[list[float]]]) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for t, people in enumerate(frames):
        doc = {"version": 1.3, "people": [{"person_id": [-1], "pose_keypoints_2d": p} for p in people]}
        (folder / f"frame{t}_keypoints.json").write_text(json.dumps(doc))


# ---------------------------------------------------------------------------------------------- formats

def test_formats_load_and_flip_tables_mirror_names():
    for name in FORMATS:
        f = load_format(name)
        assert len(f.joints) == len(f.offsets) == len(f.slots) == len(f.flip) == f.num_keypoints
        assert all(f.flip[f.flip[i]] == i for i in range(f.num_keypoints))            # involution
        for i, j in enumerate(f.flip):
            a, b = f.names[i], f.names[j]
            mirrored = (a.replace("left", "#").replace("right", "left").replace("#", "right"))
            mirrored = re.sub(r"^L(?=[A-Z])|^R(?=[A-Z])", lambda m: "R" if m.group() == "L" else "L", mirrored)
            assert b == mirrored, (name, a, b)
            assert f.offsets[i][0] == -f.offsets[j][0] and f.offsets[i][1:] == f.offsets[j][1:]
            assert JOINT_NAMES[f.joints[j]] == JOINT_NAMES[f.joints[i]].replace("left", "#").replace(
                "right", "left").replace("#", "right")


def test_slotted_keypoints_share_the_canonical_marker():
    for name in FORMATS:
        f = load_format(name)
        slots = [s for s in f.slots if s >= 0]
        assert len(slots) == len(set(slots))
        for i, s in enumerate(f.slots):
            if s >= 0:
                assert (f.joints[i], f.offsets[i]) == (CANONICAL.joints[s], CANONICAL.offsets[s]), (name, f.names[i])
    assert canonical_mask(load_format("body25")).all()
    assert canonical_mask(load_format("coco18")).sum() == 18
    assert canonical_mask(load_format("coco17")).sum() == 17
    assert not canonical_mask(load_format("coco17"))[[1, 8]].any()                      # no neck, no mid-hip


def test_marker_positions_rest_and_turned():
    p = rest_joints()
    eye = torch.eye(3).expand(22, 3, 3)
    m = marker_positions(p, eye, CANONICAL)
    head, nose = p[JOINT_NAMES.index("head")], m[CANONICAL.index("Nose")]
    assert nose[2] > head[2] + 0.05 and abs(nose[1] - head[1]) < 0.05
    assert m[CANONICAL.index("LEye"), 0] > 0 > m[CANONICAL.index("REye"), 0]          # left is +X
    lank = m[CANONICAL.index("LAnkle")]
    assert m[CANONICAL.index("LHeel"), 2] < lank[2] < m[CANONICAL.index("LBigToe"), 2]
    neck = m[CANONICAL.index("Neck")]
    assert torch.allclose(neck, (m[CANONICAL.index("LShoulder")] + m[CANONICAL.index("RShoulder")]) / 2, atol=1e-6)
    # turning the whole body to face +X turns the offsets with it; batched shapes pass through
    R = axis_rotation("Y", torch.tensor(torch.pi / 2))
    m2 = marker_positions((p @ R.T).expand(2, 3, 22, 3), R.expand(2, 3, 22, 3, 3), CANONICAL)
    assert m2.shape == (2, 3, 25, 3)
    assert torch.allclose(m2[1, 2], m @ R.T, atol=1e-6)
    assert m2[0, 0, 0, 0] > (p @ R.T)[JOINT_NAMES.index("head"), 0] + 0.05


def test_to_canonical_slots():
    f = load_format("coco17")
    kp = torch.rand(2, 5, 17, 3) + 0.1
    c = to_canonical(kp, f)
    assert c.shape == (2, 5, NUM_CANONICAL, 3)
    assert torch.equal(c[..., 5, :], kp[..., f.index("left_shoulder"), :])
    assert torch.equal(c[..., 9, :], kp[..., f.index("right_hip"), :])
    assert torch.equal(c[..., 16, :], kp[..., f.index("left_eye"), :])
    assert (c[..., [1, 8, 19, 20, 21, 22, 23, 24], :] == 0).all()
    b = torch.rand(3, 25, 3)
    assert torch.equal(to_canonical(b, CANONICAL), b)
    mp = load_format("mediapipe33")
    cm = to_canonical(torch.rand(4, 33, 3), mp)
    assert (cm[:, ~canonical_mask(mp)] == 0).all() and (cm[:, canonical_mask(mp)] > 0).any()
    with pytest.raises(ValueError):
        to_canonical(torch.rand(4, 18, 3), f)


# ---------------------------------------------------------------------------------------------- readers

@pytest.mark.parametrize("fmt", ["body25", "coco18"])
def test_openpose_round_trip(tmp_path, fmt):
    arr = person(12, -0.3, 0.02, fmt)
    arr[5, 3] = 0                                                   # one missing keypoint
    write_openpose_folder(tmp_path / "clip", kp_of(arr, fmt))
    kp = read_keypoints(tmp_path / "clip")
    assert kp.format == fmt and (kp.width, kp.height, kp.fps) == (1920, 1080, 30.0)
    assert kp.data.shape == (1, 12, load_format(fmt).num_keypoints, 3) and kp.data.dtype == torch.float32
    assert torch.allclose(kp.data[0], torch.as_tensor(arr, dtype=torch.float32), atol=1e-3)
    assert kp.canonical().shape == (1, 12, 25, 3)
    assert read_keypoints(tmp_path / "clip", fps=24).fps == 24


def test_normalised_coordinates(tmp_path):
    arr = person(8, 0.0, 0.01)
    norm = arr.copy()
    norm[..., 0] /= 1920
    norm[..., 1] /= 1080
    write_frames(tmp_path / "n", [[f.reshape(-1).tolist()] for f in norm])
    with pytest.raises(KeypointError, match="normalised"):
        read_keypoints(tmp_path / "n")
    assert torch.allclose(read_keypoints(tmp_path / "n", image_size=(1920, 1080)).data[0],
                          torch.as_tensor(arr), atol=1e-2)
    (tmp_path / "n" / "camera.json").write_text('{"width": 1920, "height": 1080, "focal": 1500}')
    kp = read_keypoints(tmp_path / "n")
    assert torch.allclose(kp.data[0], torch.as_tensor(arr), atol=1e-2) and kp.width == 1920
    signed = arr.copy()                                    # OpenPose --keypoint_scale 4: [-1, 1]
    signed[..., 0] = signed[..., 0] / 1920 * 2 - 1
    signed[..., 1] = signed[..., 1] / 1080 * 2 - 1
    write_frames(tmp_path / "s", [[f.reshape(-1).tolist()] for f in signed])
    assert (signed[..., :2] < 0).any()
    assert torch.allclose(read_keypoints(tmp_path / "s", image_size=(1920, 1080)).data[0],
                          torch.as_tensor(arr), atol=1e-2)


def test_confidence_clamped_and_low_confidence_missing(tmp_path):
    arr = person(6, 0.0, 0.0)
    arr[:, 0, 2] = 1.7
    arr[:, 1, 2] = 0.01
    write_frames(tmp_path / "c", [[f.reshape(-1).tolist()] for f in arr])
    d = read_keypoints(tmp_path / "c").data[0]
    assert (d[:, 0, 2] == 1).all() and (d[:, 1] == 0).all()


def test_coco17_json_list_and_annotations(tmp_path):
    a, b = person(6, -0.5, 0.0, "coco17"), person(6, 0.5, 0.0, "coco17")
    dets = [{"image_id": t, "category_id": 1, "score": 0.9, "keypoints": p[t].reshape(-1).tolist()}
            for t in range(6) if t != 3 for p in (b, a)]                  # image 3: no detection
    (tmp_path / "r.json").write_text(json.dumps(dets))
    kp = read_keypoints(tmp_path / "r.json")
    assert kp.format == "coco17" and kp.data.shape == (2, 6, 17, 3) and kp.width is None
    assert (kp.data[:, 3] == 0).all()
    xs = kp.data[:, 0, :, 0].mean(-1)
    assert (xs - torch.tensor([b[0, :, 0].mean(), a[0, :, 0].mean()])).abs().max() < 1e-3  # b first (listed first)
    ann = [{**d, "image_id": f"img_{d['image_id']}"} for d in dets]
    (tmp_path / "a.json").write_text(json.dumps({"annotations": ann}))
    assert read_keypoints(tmp_path / "a.json").data.shape == (2, 5, 17, 3)  # string ids: only listed images


def _mmpose_instance(p: np.ndarray, t: int, **extra) -> dict:
    return {"keypoints": p[t, :, :2].tolist(), "keypoint_scores": p[t, :, 2].tolist(), "bbox": [[0, 0, 9, 9]],
            "bbox_score": 0.9, **extra}


def test_mmpose_predictions_video_and_image(tmp_path):
    a, b = person(8, -0.5, 0.0, "halpe26"), person(8, 0.5, 0.0, "halpe26")
    info = [{"frame_id": t + 1, "instances": [] if t == 3 else [_mmpose_instance(p, t) for p in (b, a)]}
            for t in range(8) if t != 4]                              # frame 4 left out, frame 3 empty
    (tmp_path / "v.json").write_text(json.dumps({"meta_info": {"dataset_name": "halpe26"}, "instance_info": info}))
    kp = read_keypoints(tmp_path / "v.json")
    assert kp.format == "halpe26" and kp.data.shape == (2, 8, 26, 3)
    assert (kp.data[:, 3:5] == 0).all()
    xs = kp.data[:, 0, :, 0].mean(-1)
    assert (xs - torch.tensor([b[0, :, 0].mean(), a[0, :, 0].mean()])).abs().max() < 1e-3
    # Halpe-26 fills every canonical BODY_25 slot, the same values as BODY_25 keypoints would
    ref = person(1, 0.5, 0.0, "body25")
    assert torch.allclose(kp.canonical()[0, 0], torch.as_tensor(ref[0], dtype=torch.float32), atol=1e-3)
    # MMPoseInferencer (pred_out_dir) writes the list of frames itself, without instance_info
    (tmp_path / "inf.json").write_text(json.dumps(info))
    assert torch.equal(read_keypoints(tmp_path / "inf.json").data, kp.data)
    # one image: instance_info is the list of instances; COCO-17 models give 17 keypoints
    c = person(1, 0.0, 0.0, "coco17")
    (tmp_path / "i.json").write_text(json.dumps({"instance_info": [_mmpose_instance(c, 0)]}))
    kp = read_keypoints(tmp_path / "i.json")
    assert kp.format == "coco17" and torch.allclose(kp.data[0], torch.as_tensor(c, dtype=torch.float32))
    (tmp_path / "img.json").write_text(json.dumps([_mmpose_instance(c, 0)]))         # MMPoseInferencer, one image
    assert torch.equal(read_keypoints(tmp_path / "img.json").data, kp.data)


def test_mmpose_wholebody_reads_body_and_feet_and_track_ids(tmp_path):
    h = person(3, 0.0, 0.0, "halpe26")
    whole = np.zeros((3, 133, 3))
    whole[:, :17] = h[:, :17]
    whole[:, [17, 20, 18, 21, 19, 22]] = h[:, 20:26]              # WholeBody feet, in their own order
    whole[:, 23:] = 7.0                                            # face and hands: not read
    info = [{"frame_id": t, "instances": [_mmpose_instance(whole, t, track_id=5)]} for t in range(3)]
    (tmp_path / "w.json").write_text(json.dumps({"instance_info": info}))
    kp = read_keypoints(tmp_path / "w.json")
    assert kp.format == "halpe26" and kp.data.shape == (1, 3, 26, 3)
    assert torch.allclose(kp.data[0, :, 20:], torch.as_tensor(h[:, 20:], dtype=torch.float32))
    assert (kp.data[0, :, 17:20] == 0).all()                      # no head, neck or hip in WholeBody


def test_malformed_mmpose_inputs(tmp_path):
    def err(doc) -> str:
        (tmp_path / "m.json").write_text(json.dumps(doc))
        with pytest.raises(KeypointError) as e:
            read_keypoints(tmp_path / "m.json")
        return str(e.value)
    good = _mmpose_instance(person(1, 0.0, 0.0, "coco17"), 0)
    assert "is not a list" in err({"instance_info": 3})
    assert "14 keypoints" in err({"instance_info": [{**good, "keypoints": good["keypoints"][:14]}]})
    bad = {**good, "keypoint_scores": good["keypoint_scores"][:-1]}
    assert "frame 1" in (m := err({"instance_info": [{"frame_id": 0, "instances": [good]},
                                                     {"frame_id": 1, "instances": [bad]}]})) and "(17,)" in m
    assert "no person" in err({"instance_info": [{"frame_id": 0, "instances": []}]})


def test_alphapose_results_halpe_keypoints_and_idx_tracks(tmp_path):
    """AlphaPose writes COCO-style lists: Halpe-26 (or 136, which begins with it) triples, string image
    ids, PoseFlow's track in ``idx``."""
    a, b = swapping_pair(6, "halpe26")
    dets = [{"image_id": f"{t}.jpg", "category_id": 1, "keypoints": p[t].reshape(-1).tolist(), "idx": [i]}
            for t in range(6) for i, p in ((4, a), (9, b))[::1 - 2 * (t % 2)]]
    (tmp_path / "ap.json").write_text(json.dumps(dets))
    kp = read_keypoints(tmp_path / "ap.json")
    assert kp.format == "halpe26" and kp.data.shape == (2, 6, 26, 3)
    assert torch.allclose(kp.data[0], torch.as_tensor(a, dtype=torch.float32), atol=1e-3)      # idx 4 first
    wide = [{**d, "keypoints": d["keypoints"] + [0.0] * 330} for d in dets]                   # Halpe-136
    (tmp_path / "ap136.json").write_text(json.dumps(wide))
    assert torch.allclose(read_keypoints(tmp_path / "ap136.json").data, kp.data)
    mixed = [dets[0], {**dets[1], "keypoints": dets[1]["keypoints"][:51]}]
    (tmp_path / "mixed.json").write_text(json.dumps(mixed))
    assert "[51, 78]" in _error(tmp_path / "mixed.json")


def test_npz_single_and_multi_person(tmp_path):
    arr = person(7, 0.0, 0.01, "mediapipe33")
    np.savez(tmp_path / "one.npz", keypoints=arr, format="mediapipe33", fps=25.0, width=1920, height=1080)
    kp = read_keypoints(tmp_path / "one.npz")
    assert (kp.format, kp.fps, kp.width, kp.height) == ("mediapipe33", 25.0, 1920, 1080)
    assert torch.allclose(kp.data[0], torch.as_tensor(arr, dtype=torch.float32))
    two = np.stack([arr, person(7, 1.0, -0.01, "mediapipe33")])
    np.savez(tmp_path / "two.npz", keypoints=two, format="mediapipe33")
    kp2 = read_keypoints(tmp_path / "two.npz")
    assert kp2.data.shape == (2, 7, 33, 3) and kp2.fps is None
    assert torch.allclose(kp2.data, torch.as_tensor(two, dtype=torch.float32))


def test_two_people_crossing_are_tracked(tmp_path):
    T = 40
    a = person(T, -1.2, 0.06)                       # same body as b; they coincide at frame 20,
    b = person(T, 1.2, -0.06)                       # only their motion tells them apart after it
    rng = np.random.default_rng(0)
    frames = [[p[t].reshape(-1).tolist() for p in ((a, b) if rng.random() < 0.5 else (b, a))] for t in range(T)]
    write_frames(tmp_path / "x", frames)
    kp = read_keypoints(tmp_path / "x")
    assert kp.persons == 2
    got = kp.data.numpy()
    truth = [a, b] if abs(got[0, 0, 0, 0] - a[0, 0, 0]) < 1 else [b, a]
    for p in range(2):
        assert np.abs(got[p] - truth[p]).max() < 1e-2


def test_gap_bridged_and_long_gap_splits(tmp_path):
    a = person(60, -0.5, 0.01)
    short = [[] if 20 <= t < 30 else [a[t].reshape(-1).tolist()] for t in range(60)]
    write_frames(tmp_path / "g", short)
    kp = read_keypoints(tmp_path / "g")
    assert kp.persons == 1 and (kp.data[0, 20:30] == 0).all() and (kp.data[0, 30:, :, 2] > 0).all()
    long = [[] if 10 <= t < 40 else [a[t].reshape(-1).tolist()] for t in range(60)]
    write_frames(tmp_path / "h", long)
    kp = read_keypoints(tmp_path / "h")
    assert kp.persons == 2 and (kp.data[0, 40:] == 0).all() and (kp.data[1, :40] == 0).all()


def test_short_spurious_tracks_dropped(tmp_path):
    a = person(20, 0.0, 0.0)
    ghost = person(2, 2.0, 0.0)
    frames = [[a[t].reshape(-1).tolist()] + ([ghost[t - 5].reshape(-1).tolist()] if 5 <= t < 7 else [])
              for t in range(20)]
    write_frames(tmp_path / "s", frames)
    assert read_keypoints(tmp_path / "s").persons == 1


# ---------------------------------------------------------------------------------------------- errors

def _error(path, **kw) -> str:
    with pytest.raises(KeypointError) as e:
        read_keypoints(path, **kw)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_present_spans_first_to_last_detection():
    data = torch.zeros(2, 6, 25, 3)
    data[0, :, 0, 2] = 0.9
    data[1, [2, 4], 3, 2] = 0.9                                  # seen at 2 and 4: present 2..4
    got = Keypoints(data, "body25").present()
    assert got.tolist() == [[True] * 6, [False, False, True, True, True, False]]


def test_openpose_person_ids_are_the_tracks(tmp_path):
    """OpenPose --tracking writes person_id: the tracks follow it, even where people swap places."""
    a, b = swapping_pair(12)
    (tmp_path / "t").mkdir()
    for t in range(12):
        people = [{"person_id": [i], "pose_keypoints_2d": p[t].reshape(-1).tolist()} for i, p in ((7, a), (3, b))]
        (tmp_path / "t" / f"f{t}_keypoints.json").write_text(json.dumps({"people": people[::1 - 2 * (t % 2)]}))
    kp = read_keypoints(tmp_path / "t").data
    assert kp.shape[0] == 2 and torch.allclose(kp[0], torch.as_tensor(a, dtype=torch.float32), atol=1e-3)


def _yolo_line(p: np.ndarray, t: int, conf: bool = True, extra: tuple = ()) -> str:
    """One Ultralytics YOLO-pose label line of person p at frame t (1920 x 1080, normalised)."""
    xy = p[t, :, :2] / np.array([1920.0, 1080.0])
    kp = np.concatenate([xy, p[t, :, 2:]], 1) if conf else xy
    return " ".join(f"{v:g}" for v in [0, 0.5, 0.5, 0.1, 0.3, *kp.reshape(-1), *extra])


@pytest.mark.parametrize("conf,extra", [(True, ()), (False, ()), (True, (0.87,)), (True, (0.87, "id"))])
def test_yolo_pose_label_folder(tmp_path, conf, extra):
    a, b = person(8, -0.5, 0.0, "coco17"), person(8, 0.5, 0.0, "coco17")
    folder = tmp_path / "labels"
    folder.mkdir()
    for t in range(8):
        if t != 3:                                     # Ultralytics writes no file for a frame without anyone
            lines = [_yolo_line(p, t, conf, tuple(i + 2 if e == "id" else e for e in extra))
                     for i, p in enumerate((a, b))]
            (folder / f"clip_{t + 1}.txt").write_text("\n".join(lines) + "\n")
    with pytest.raises(KeypointError, match="image size is unknown"):
        read_keypoints(folder)
    kp = read_keypoints(folder, image_size=(1920, 1080))
    assert kp.format == "coco17" and kp.data.shape == (2, 8, 17, 3) and (kp.data[:, 3] == 0).all()
    want = torch.as_tensor(np.stack([a, b]), dtype=torch.float32)
    if not conf:
        want[..., 2] = 1.0
    order = [0, 1] if torch.allclose(kp.data[0, 0], want[0, 0], atol=0.05) else [1, 0]
    keep = torch.arange(8) != 3
    assert torch.allclose(kp.data[:, keep], want[order][:, keep], atol=0.05)


def test_yolo_track_ids_and_bad_lines(tmp_path):
    a, b = swapping_pair(6, "coco17")
    left, right = person(6, -0.5, 0.0, "coco17"), person(6, 0.5, 0.0, "coco17")
    (tmp_path / "t").mkdir()
    for t in range(6):
        lines = [_yolo_line(a, t, extra=(0.9, 7)), _yolo_line(b, t, extra=(0.9, 3))][::1 - 2 * (t % 2)]
        (tmp_path / "t" / f"v_{t}.txt").write_text("\n".join(lines))
    kp = read_keypoints(tmp_path / "t", image_size=(1920, 1080)).data
    first = 0 if torch.allclose(kp[0, 0, :, :2], torch.as_tensor(a[0, :, :2], dtype=torch.float32), atol=0.05) else 1
    assert torch.allclose(kp[first, :, :, :2], torch.as_tensor(a[:, :, :2], dtype=torch.float32), atol=0.05)
    (tmp_path / "two").mkdir()                         # two label files of one frame: both people read
    for name, p in (("a_1.txt", left), ("b_1.txt", right)):
        (tmp_path / "two" / name).write_text(_yolo_line(p, 0, extra=(0.9, float("nan"))))
    assert read_keypoints(tmp_path / "two", image_size=(1920, 1080)).data.shape[:2] == (2, 1)
    (tmp_path / "t" / "v_6.txt").write_text("0 0.5 0.5 0.1\n")
    with pytest.raises(KeypointError, match="v_6.txt: line 1: 4 numbers"):
        read_keypoints(tmp_path / "t", image_size=(1920, 1080))


def test_malformed_openpose_inputs(tmp_path):
    good = person(3, 0.0, 0.0)[0].reshape(-1).tolist()
    assert "no such file" in _error(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    assert "empty" in (m := _error(tmp_path / "empty")) and "no OpenPose" in m and "_keypoints.json" in m
    write_frames(tmp_path / "trunc", [[good], [good]])
    f = tmp_path / "trunc" / "frame1_keypoints.json"
    f.write_text(f.read_text()[:40])
    assert "frame1_keypoints.json" in (m := _error(tmp_path / "trunc")) and "invalid JSON" in m
    write_frames(tmp_path / "count", [[good], [good[:-1]]])
    assert "frame1_keypoints.json" in (m := _error(tmp_path / "count")) and "74" in m
    bad = list(good)
    bad[4] = float("nan")
    write_frames(tmp_path / "nan", [[good], [bad]])  # NaN: that keypoint is missing, the rest is read
    kp = read_keypoints(tmp_path / "nan").data
    assert kp[0, 1, 1].tolist() == [0.0, 0.0, 0.0] and (kp[0, 1, 0] == kp[0, 0, 0]).all()
    assert (kp[0, 1, 2:] == kp[0, 0, 2:]).all()
    bad[4] = float("inf")
    write_frames(tmp_path / "inf", [[good], [bad]])
    assert "frame1_keypoints.json" in (m := _error(tmp_path / "inf")) and "inf" in m
    write_frames(tmp_path / "nobody", [[], []])
    assert "nobody" in (m := _error(tmp_path / "nobody")) and "no person" in m
    write_frames(tmp_path / "cam", [[good]])
    (tmp_path / "cam" / "camera.json").write_text('{"width": -3, "height": 1080}')
    assert "camera.json" in (m := _error(tmp_path / "cam")) and "width" in m
    one = sorted((tmp_path / "count").glob("*_keypoints.json"))[0]
    assert "pass the folder" in _error(one)
    (tmp_path / "x.txt").write_text("hi")
    assert "x.txt" in _error(tmp_path / "x.txt")


def test_malformed_coco_and_npz_inputs(tmp_path):
    (tmp_path / "c.json").write_text(json.dumps([{"image_id": 0, "keypoints": [1.0] * 50}]))
    assert "c.json" in (m := _error(tmp_path / "c.json")) and "50" in m
    (tmp_path / "d.json").write_text('{"images": []}')
    assert "d.json" in _error(tmp_path / "d.json")
    (tmp_path / "e.json").write_text("[]")
    assert "no person" in _error(tmp_path / "e.json")
    arr = person(4, 0.0, 0.0)
    np.savez(tmp_path / "fmt.npz", keypoints=arr, format="body99")
    assert "fmt.npz" in (m := _error(tmp_path / "fmt.npz")) and "body99" in m
    np.savez(tmp_path / "shape.npz", keypoints=arr[..., :2], format="body25")
    assert "shape.npz" in (m := _error(tmp_path / "shape.npz")) and "(4, 25, 2)" in m
    np.savez(tmp_path / "k.npz", keypoints=arr, format="coco17")
    assert "k.npz" in _error(tmp_path / "k.npz")
    np.savez(tmp_path / "nokp.npz", format="body25")
    assert "keypoints" in _error(tmp_path / "nokp.npz")
    arr[1, 2, 0] = np.inf
    np.savez(tmp_path / "inf.npz", keypoints=arr, format="body25")
    assert "inf.npz" in (m := _error(tmp_path / "inf.npz")) and "inf" in m
    (tmp_path / "broken.npz").write_bytes(b"not a zip")
    assert "broken.npz" in (m := _error(tmp_path / "broken.npz")) and "zip" in m and "pickle" not in m
    np.savez(tmp_path / "obj.npz", keypoints=np.array([{"x": 1}], dtype=object), format="body25")
    assert "obj.npz" in (m := _error(tmp_path / "obj.npz")) and "'keypoints'" in m and "pickle" not in m
    np.savez(tmp_path / "objfmt.npz", keypoints=arr, format=np.array([None], dtype=object))
    assert "objfmt.npz" in (m := _error(tmp_path / "objfmt.npz")) and "'format'" in m


# ---------------------------------------------------------------------------------------------- examples

EXAMPLES_DIR = Path(__file__).resolve().parent.parent / "assets" / "examples"
CMU_DIR = Path(__file__).resolve().parent.parent.parent / "shared" / "data" / "cmu"


@pytest.mark.parametrize("name", ["walk_clean", "walk_legs_hidden", "dance_missing_frames"])
def test_shipped_examples_read_and_match_ground_truth(name):
    kp = read_keypoints(EXAMPLES_DIR / name)
    gt = np.load(EXAMPLES_DIR / name / "ground_truth.npz")
    assert kp.format == "body25" and kp.persons == 1 and (kp.width, kp.height) == (1920, 1080)
    assert gt["joints"].shape == (kp.frames, 12, 3) and 4.0 <= kp.frames / float(gt["fps"]) <= 6.0
    uv, _ = CAM.project(torch.as_tensor(gt["joints"]))
    d = kp.data[0]
    for slot, j in [(5, 6), (2, 7), (13, 2), (10, 3), (7, 10), (4, 11)]:   # LShoulder, RShoulder, knees, wrists
        seen = d[:, slot, 2] > 0
        assert (d[seen, slot, :2] - uv[seen, j]).norm(dim=-1).mean() < 5.0
    gone = (d[:, :, 2] == 0).all(-1)
    legs = (d[:, [9, 10, 11, 12, 13, 14], 2] == 0).all(-1)
    if name == "walk_legs_hidden":
        assert 0.38 <= legs.float().mean() <= 0.42 and not gone.any()
    elif name == "dance_missing_frames":
        assert 0.08 <= gone.float().mean() <= 0.15
    else:
        assert not legs.any()
    assert (torch.as_tensor(gt["hidden"]) == (d[:, [12, 9, 13, 10, 14, 11, 5, 2, 6, 3, 7, 4], 2] == 0)).all()


@pytest.mark.skipif(not (CMU_DIR / "08_04.bvh").is_file(), reason="CMU clips not available")
def test_examples_are_deterministic(tmp_path):
    pytest.importorskip("seqprior.bvh")
    from seqprior.examples import EXAMPLES, build_example
    spec = EXAMPLES[0]
    build_example(spec, CMU_DIR, tmp_path)
    for f in ["000000_keypoints.json", "000077_keypoints.json", "camera.json"]:
        assert (tmp_path / spec.name / f).read_text() == (EXAMPLES_DIR / spec.name / f).read_text()


def test_mirror_canonical_swaps_partners_negates_x_and_is_an_involution():
    from seqprior.keypoint_formats import mirror_canonical
    x = torch.randn(2, 5, 25, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    m = mirror_canonical(x)
    assert torch.equal(mirror_canonical(m), x)
    left, right = CANONICAL.names.index("LElbow"), CANONICAL.names.index("RElbow")
    assert torch.equal(m[..., left, 0], -x[..., right, 0]) and torch.equal(m[..., left, 1:], x[..., right, 1:])


def test_halpe_head_keypoint_is_the_top_of_the_head():
    from seqprior.skeleton import SKELETON
    f = load_format("halpe26")
    head = f.names.index("head")
    assert f.joints[head] == JOINT_NAMES.index("head") and f.offsets[head] == (0.0, SKELETON.head_top, 0.0)
    assert f.slots[head] == -1                                 # no BODY_25 counterpart: the prior never sees it
