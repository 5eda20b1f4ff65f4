"""Readers and writers for 2D keypoint inputs.

Supported inputs (see DESIGN.md, INPUT): a folder of OpenPose ``*_keypoints.json`` frame files
(BODY_25 or COCO-18, told apart by length; optional ``camera.json``), a folder of Ultralytics YOLO-pose
label ``.txt`` files (COCO-17, normalised), a COCO-style result ``.json`` (a list of detections or
``{"annotations": [...]}``; COCO-17, or Halpe-26 / 136 as AlphaPose writes them), MMPose's saved
predictions ``.json`` (``instance_info``, or MMPoseInferencer's list of frames or of one image's
instances; COCO-17, Halpe-26 or COCO-WholeBody), or a ``.npz`` with ``keypoints`` (T, K, 3) or
(P, T, K, 3) in pixels and ``format``. Everything becomes a ``Keypoints``: (P, T, K, 3) x, y,
confidence in pixels, one track per person, confidence 0 (and x = y = 0) where a keypoint is missing.
Every malformed input raises ``KeypointError`` with one line naming the file and the problem.
"""
from __future__ import annotations

import json
import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import Tensor

from .keypoint_formats import FORMATS, load_format, to_canonical
from .motion import source_positions

MIN_CONFIDENCE = 0.05          # below this a keypoint counts as missing
MIN_FPS = 1.0                  # slower input is refused when resampled (30 / fps times as many frames)
OPENPOSE_LENGTHS = {75: "body25", 54: "coco18"}
# COCO-style result lists and MMPose predictions by keypoints per person: (format, per keypoint of the
# format the index it is read from, -1 for none). COCO-WholeBody's body and feet (its first 23) go to
# Halpe-26's slots; Halpe-136 (AlphaPose) begins with Halpe-26.
KEYPOINT_SETS = {17: ("coco17", tuple(range(17))), 26: ("halpe26", tuple(range(26))),
                 133: ("halpe26", tuple(range(17)) + (-1, -1, -1, 17, 20, 18, 21, 19, 22)),
                 136: ("halpe26", tuple(range(26)))}
KEYPOINT_SET_NAMES = "17 (COCO), 26 (Halpe), 133 (COCO-WholeBody) or 136 (Halpe-136)"


def _to_format(values, K: int, where) -> np.ndarray:
    """x, y, c numbers of n people in a ``KEYPOINT_SETS`` set of K -> (n, K', 3) in its format
    (``_as_people``'s checks and clean-up first)."""
    slots = np.array(KEYPOINT_SETS[K][1])
    a = _as_people(values, K, where)
    return np.where(slots[:, None] >= 0, a[:, slots.clip(min=0)], 0.0)


class KeypointError(ValueError):
    """Bad keypoint input. ``str(err)`` is one line: ``FILE: problem``."""

    def __init__(self, path: str | Path, problem: str):
        super().__init__(f"{path}: {' '.join(str(problem).split())}")


@dataclass
class Keypoints:
    """data: (P, T, K, 3) float32 x, y, confidence in pixels (confidence 0 = missing, x = y = 0 there)."""
    data: Tensor
    format: str
    fps: float | None = None
    width: int | None = None
    height: int | None = None
    source: str = ""

    @property
    def persons(self) -> int:
        return self.data.shape[0]

    @property
    def frames(self) -> int:
        return self.data.shape[1]

    def present(self) -> Tensor:
        """(P, T) bool: each track's frames from its first detection to its last (frames without
        detection inside that span count as present: the person is there, only unseen)."""
        seen = (self.data[..., 2] > 0).any(-1)                                   # (P, T)
        return (seen.cummax(1).values & seen.flip(1).cummax(1).values.flip(1))

    def canonical(self) -> Tensor:
        """(P, T, 25, 3) in canonical BODY_25 slots, confidence 0 in slots the format lacks."""
        return to_canonical(self.data, load_format(self.format))


def resample_keypoints(kp: Keypoints, fps: float) -> Keypoints:
    """The same tracks at another frame rate, covering the whole clip (``motion.source_positions``).
    Each output frame is a tent-weighted mean of the input frames within one output frame period of it
    (one input frame when upsampling: linear interpolation; when downsampling all of them, so that no
    observation is dropped and the noise averages, as an anti-aliasing filter would), over the frames
    where the keypoint is seen; it is missing where the frames that saw it hold less than half the
    tent's weight (a lone missing frame is bridged, a gap is not filled). Tracks without a rate are
    taken to be at ``fps`` already."""
    P, T, K, _ = kp.data.shape
    src = float(kp.fps or fps)
    if min(src, fps) < MIN_FPS:       # at 0.01 fps a 4 s clip of 120 frames would become 360 000 frames at 30
        raise KeypointError(kp.source or "keypoints", f"frame rate {min(src, fps):g} fps is below {MIN_FPS:g} fps: "
                            "there is no motion to follow")
    pos = source_positions(T, src, fps)                                          # (N,) in input frames
    width = max(1.0, src / fps)                                                  # input frames per output frame
    reach = math.ceil(width)
    j = pos.floor().long()[:, None] + torch.arange(-reach, reach + 1)            # (N, M)
    tent = (1 - (j - pos[:, None]).abs() / width).clamp(min=0).to(kp.data.dtype)
    x = kp.data[:, j.clamp(0, T - 1)]                                            # (P, N, M, K, 3)
    w = tent[None, :, :, None] * (x[..., 2] > 0)                                 # (P, N, M, K)
    seen = w.sum(2)                                                              # (P, N, K)
    mean = (w[..., None] * x).sum(2) / seen.clamp(min=1e-12)[..., None]
    ok = seen >= 0.5 * tent.sum(1)[None, :, None] - 1e-6
    return Keypoints(torch.where(ok[..., None], mean, torch.zeros_like(mean)), kp.format, fps, kp.width,
                     kp.height, kp.source)


@dataclass(frozen=True)
class TrackConfig:
    max_gap: int = 15            # frames a person may vanish and still continue its track
    max_cost: float = 1.0        # match threshold: keypoint distance in units of the person's bbox size
    min_visible: int = 3         # fewer visible keypoints: not a person (detector noise)
    min_frames: int = 5          # shorter tracks are dropped (unless the clip is shorter)


@dataclass
class _Raw:
    """What a reader found: per frame an (n_t, K, 3) array of detections, optional ids per detection."""
    frames: list[np.ndarray]
    format: str
    ids: list[list[int]] | None = None
    fps: float | None = None
    width: int | None = None
    height: int | None = None
    unit: bool | None = None          # coordinates in [0, 1] of the image (None: told from the values)


# ----------------------------------------------------------------------------------------------
# validation helpers

def _as_people(values, K: int, where: str | Path) -> np.ndarray:
    """Flat x, y, c numbers for n people -> (n, K, 3) float64, confidence clamped, low confidence and NaN
    keypoints zeroed (missing)."""
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise KeypointError(where, "keypoint values are not numbers") from None
    a = a.reshape(-1, K, 3)
    if np.isinf(a).any():
        raise KeypointError(where, "keypoints contain inf values")
    # NaN is how many pipelines write "not detected": that keypoint is missing, like confidence 0
    a[np.isnan(a).any(axis=-1)] = 0.0
    a[..., 2] = a[..., 2].clip(0.0, 1.0)
    a[a[..., 2] < MIN_CONFIDENCE] = 0.0
    return a


def _load_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise KeypointError(path, f"invalid JSON ({e})") from None


def natural_key(s: str) -> list:
    """Sort key treating digit runs as numbers: frame2 < frame10."""
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", s)]


def read_camera_json(folder: str | Path) -> dict | None:
    """``FOLDER/camera.json`` -> {"width", "height", "focal" (or None), optional "fps" and "pitch" (degrees,
    > 0 looks up)} or None if absent."""
    path = Path(folder) / "camera.json"
    if not path.is_file():
        return None
    cam = _load_json(path)
    if not isinstance(cam, dict):
        raise KeypointError(path, "expected a JSON object with width and height")
    for key in ("width", "height"):
        v = cam.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not v > 0 or v != int(v):
            raise KeypointError(path, f"{key} must be a positive integer, got {v!r}")
        cam[key] = int(v)
    for key in ("focal", "fps"):
        v = cam.get(key)
        if v is not None and (not isinstance(v, (int, float)) or not math.isfinite(v) or not v > 0):
            raise KeypointError(path, f"{key} must be a positive number, got {v!r}")
    pitch = cam.get("pitch")
    if pitch is not None and (not isinstance(pitch, (int, float)) or isinstance(pitch, bool) or not -90 < pitch < 90):
        raise KeypointError(path, f"pitch must be degrees between -90 and 90, got {pitch!r}")
    cam.setdefault("focal", None)
    return cam


# ----------------------------------------------------------------------------------------------
# readers

def _read_openpose_folder(folder: Path) -> _Raw:
    files = sorted(folder.glob("*_keypoints.json"), key=lambda p: natural_key(p.name))
    if not files:
        raise KeypointError(folder, "no OpenPose *_keypoints.json (or YOLO-pose .txt) files in the folder")
    flats, ids, fmt = [], [], None
    for f in files:
        doc = _load_json(f)
        people = doc.get("people") if isinstance(doc, dict) else None
        if not isinstance(people, list):
            raise KeypointError(f, "no 'people' list (not an OpenPose keypoint file)")
        # OpenPose writes [] when the body model was off
        people = [p for p in people if not (isinstance(p, dict) and p.get("pose_keypoints_2d") == [])]
        flat = [p.get("pose_keypoints_2d") if isinstance(p, dict) else None for p in people]
        ids.append([_openpose_id(p) for p in people])
        for v in flat:
            n = len(v) if isinstance(v, list) else None
            if n not in OPENPOSE_LENGTHS:
                raise KeypointError(f, f"pose_keypoints_2d has {n} numbers; expected 75 (BODY_25) or 54 (COCO-18)")
            if fmt is not None and OPENPOSE_LENGTHS[n] != fmt:
                raise KeypointError(f, f"pose_keypoints_2d has {n} numbers but earlier frames are {fmt}")
            fmt = OPENPOSE_LENGTHS[n]
        flats.append(flat)
    fmt = fmt or "body25"
    K = load_format(fmt).num_keypoints
    frames = [_as_people(flat, K, f) for flat, f in zip(flats, files)]
    cam = read_camera_json(folder) or {}
    return _Raw(frames, fmt, ids=_if_tracked(ids), fps=cam.get("fps"), width=cam.get("width"),
                height=cam.get("height"))


def _int_id(v) -> int | None:
    """A track id as readers write it (an int, or a list of one) -> the int, else None."""
    v = v[0] if isinstance(v, list) and len(v) == 1 else v
    return v if isinstance(v, int) and not isinstance(v, bool) else None


def _openpose_id(person) -> int | None:
    """OpenPose's ``person_id`` ([id]; -1 without --tracking) -> the id, or None where untracked."""
    v = _int_id(person.get("person_id")) if isinstance(person, dict) else None
    return v if v is not None and v >= 0 else None


def _track_id(d: dict) -> int | None:
    """A detection's ``track_id``, or AlphaPose's ``idx``, as an int, else None."""
    return _int_id(d.get("track_id", d.get("idx")))


def _if_tracked(ids: list[list]) -> list[list] | None:
    """Per-frame ids of every detection, if every detection has one (the input is tracked), else None."""
    return ids if any(ids) and all(i is not None for ds in ids for i in ds) else None


YOLO_LENGTHS = {5 + 17 * 3: True, 5 + 17 * 2: False}   # class, box, 17 keypoints: with / without confidence


def _yolo_line(values: list[float], where: str) -> tuple[np.ndarray, int | None]:
    """One YOLO-pose label line (``class cx cy w h`` then 17 x ``x y [conf]``, normalised, then the box
    confidence (``save_conf``) and a track id where written) -> ((17, 3) x, y, confidence, id or None)."""
    base = next((n for n in YOLO_LENGTHS if len(values) in (n, n + 1, n + 2)), None)
    if base is None:
        raise KeypointError(where, f"{len(values)} numbers; a YOLO-pose line has 5 + 17 x 3 (or 17 x 2), then "
                                   "optionally the confidence and a track id")
    kp = np.asarray(values[5:base], dtype=np.float64).reshape(17, 3 if YOLO_LENGTHS[base] else 2)
    if kp.shape[1] == 2:                                     # no confidences: (0, 0) marks a missing keypoint
        kp = np.concatenate([kp, (kp != 0).any(-1, keepdims=True).astype(np.float64)], 1)
    extra = [v for v in values[base:] if math.isfinite(v)]
    last = extra[-1] if extra else None
    # one extra number is the box confidence (in [0, 1]) or a track id (an integer, from 1): above 1, an id
    track = int(last) if last is not None and (len(extra) == 2 or (last == int(last) and last > 1)) else None
    return kp, track


def _read_yolo_folder(folder: Path) -> _Raw:
    """A folder of Ultralytics YOLO-pose labels (``save_txt``): one ``.txt`` per frame with detections,
    a line per person; frames are placed by the number their names end in (``video_12.txt``: frame 12;
    a missing number is a frame without detection), else in name order. Coordinates are normalised:
    the image size comes from ``camera.json`` or the flags."""
    files = sorted(folder.glob("*.txt"), key=lambda p: natural_key(p.name))
    numbers = [re.search(r"(\d+)$", f.stem) for f in files]
    order, _ = _frame_order([int(m.group(1)) for m in numbers] if all(numbers) else [f.stem for f in files])
    where = {k: t for t, k in enumerate(order)}
    rows: list[list] = [[] for _ in order]
    ids: list[list] = [[] for _ in order]
    for f, m in zip(files, numbers):
        t = where[int(m.group(1))] if all(numbers) else where[f.stem]
        for i, line in enumerate(f.read_text(errors="replace").splitlines()):
            if line.strip():
                try:
                    values = [float(v) for v in line.split()]
                except ValueError:
                    raise KeypointError(f, f"line {i + 1}: not numbers") from None
                kp, track = _yolo_line(values, f"{f}: line {i + 1}")
                rows[t].append(kp)
                ids[t].append(track)
    frames = [_as_people(np.stack(r), 17, folder) if r else np.zeros((0, 17, 3)) for r in rows]
    cam = read_camera_json(folder) or {}
    return _Raw(frames, "coco17", ids=_if_tracked(ids), fps=cam.get("fps"), width=cam.get("width"),
                height=cam.get("height"), unit=True)


def _frame_order(ids: list) -> tuple[list, bool]:
    """Frame ids -> (the frames' ids in order, whether they are integers). Integer ids span min..max,
    so missing ids are frames without detection; other ids sort by name (as strings)."""
    if ids and all(isinstance(i, int) for i in ids):
        return list(range(min(ids), max(ids) + 1)), True
    return sorted(set(map(str, ids)), key=natural_key), False


def _coco_detections(doc, path: Path) -> tuple[list, list | None]:
    """A COCO result document -> (detections, image ids listed in "images" or None)."""
    if isinstance(doc, dict) and isinstance(doc.get("annotations"), list):
        images = doc.get("images")
        ids = [im["id"] for im in images if isinstance(im, dict) and "id" in im] if isinstance(images, list) else None
        return doc["annotations"], ids or None
    if isinstance(doc, list):
        return doc, None
    raise KeypointError(path, "expected a list of COCO detections, an object with 'annotations' or MMPose "
                              "predictions ('instance_info')")


def _read_coco_json(doc, path: Path) -> _Raw:
    """COCO keypoint results (a list of detections, or ``{"annotations": [...]}``), also as AlphaPose
    writes them: x, y, score triples of a ``KEYPOINT_SETS`` set; ``track_id`` (or AlphaPose's ``idx``)
    integers on every detection are the tracks."""
    dets, image_ids = _coco_detections(doc, path)
    for i, d in enumerate(dets):
        if not isinstance(d, dict) or "image_id" not in d or not isinstance(d.get("keypoints"), list):
            raise KeypointError(path, f"detection {i} lacks image_id or a keypoints list")
    sizes = sorted({len(d["keypoints"]) for d in dets}) or [51]           # no detection at all: COCO-17
    if len(sizes) > 1 or sizes[0] % 3 or sizes[0] // 3 not in KEYPOINT_SETS:
        raise KeypointError(path, f"detections with {sizes} keypoint numbers; expected x, y, score for "
                                  f"{KEYPOINT_SET_NAMES} keypoints, the same in all")
    K = sizes[0] // 3
    order, integer = _frame_order(image_ids or [d["image_id"] for d in dets])
    if not integer:
        dets = [{**d, "image_id": str(d["image_id"])} for d in dets]
    where = {k: t for t, k in enumerate(order)}
    per_frame: list[list] = [[] for _ in order]
    for d in dets:
        if d["image_id"] not in where:
            raise KeypointError(path, f"detection for image_id {d['image_id']!r} not listed in 'images'")
        per_frame[where[d["image_id"]]].append(d)
    frames = [_to_format([d["keypoints"] for d in ds], K, path) for ds in per_frame]
    return _Raw(frames, KEYPOINT_SETS[K][0], ids=_if_tracked([[_track_id(d) for d in ds] for ds in per_frame]))


def _mmpose_instance(inst, K: int, path: Path, where: str) -> np.ndarray:
    """One MMPose instance (``keypoints`` (K, 2), ``keypoint_scores`` (K,)) -> (K, 3) x, y, score."""
    kp = inst.get("keypoints") if isinstance(inst, dict) else None
    sc = inst.get("keypoint_scores") if isinstance(inst, dict) else None
    try:
        xy, score = np.asarray(kp, dtype=np.float64), np.asarray(sc, dtype=np.float64)
    except (TypeError, ValueError):
        xy = score = np.zeros(0)
    if xy.shape != (K, 2) or score.shape != (K,):
        raise KeypointError(path, f"{where}: expected 'keypoints' ({K}, 2) and 'keypoint_scores' ({K},) numbers")
    return np.concatenate([xy, score[:, None]], axis=1)


def _read_mmpose_json(doc: dict, path: Path) -> _Raw:
    """MMPose's saved predictions: ``{"meta_info", "instance_info": [{"frame_id", "instances": [...]},
    ...]}`` for a video, or ``instance_info`` a list of instances for one image. Each instance has
    ``keypoints`` (K, 2) in pixels and ``keypoint_scores`` (K,); K is 17 (COCO), 26 (Halpe) or 133
    (COCO-WholeBody, whose body and feet are read); an integer ``track_id`` on every instance is used."""
    info = doc["instance_info"]
    if not isinstance(info, list):
        raise KeypointError(path, "'instance_info' is not a list")
    if not (info and all(isinstance(f, dict) and "instances" in f for f in info)):
        info = [{"frame_id": 0, "instances": info}]          # one image
    order, integer = _frame_order([f.get("frame_id", t) for t, f in enumerate(info)])
    where = {k: t for t, k in enumerate(order)}
    per_frame: list[list] = [[] for _ in order]
    for t, f in enumerate(info):
        if not isinstance(f["instances"], list):
            raise KeypointError(path, f"instance_info[{t}]: 'instances' is not a list")
        per_frame[where[f.get("frame_id", t) if integer else str(f.get("frame_id", t))]] += f["instances"]
    first = next((i for ds in per_frame for i in ds), None)
    K = len(first["keypoints"]) if isinstance(first, dict) and isinstance(first.get("keypoints"), list) else 17
    if K not in KEYPOINT_SETS:
        raise KeypointError(path, f"MMPose instances with {K} keypoints; expected {KEYPOINT_SET_NAMES}")
    frames, ids = [], []
    for t, ds in enumerate(per_frame):
        a = np.stack([_mmpose_instance(d, K, path, f"frame {order[t]}") for d in ds]) if ds else np.zeros((0, K, 3))
        frames.append(_to_format(a, K, path))
        ids.append([_track_id(d) for d in ds])
    return _Raw(frames, KEYPOINT_SETS[K][0], ids=_if_tracked(ids))


def _read_json(path: Path) -> _Raw:
    doc = _load_json(path)
    if isinstance(doc, dict) and "instance_info" in doc:
        return _read_mmpose_json(doc, path)
    # MMPoseInferencer's pred_out_dir: a video's [{"frame_id", "instances"}, ...] or an image's instances
    if isinstance(doc, list) and doc and all(isinstance(d, dict) for d in doc) and \
            (all("instances" in d for d in doc) or all("keypoint_scores" in d for d in doc)):
        return _read_mmpose_json({"instance_info": doc}, path)
    if isinstance(doc, dict) and "people" in doc:
        raise KeypointError(path, "one OpenPose frame file: pass the folder that holds the clip's frames")
    return _read_coco_json(doc, path)


def _npz_array(z, key: str, path: Path) -> np.ndarray:
    try:
        return z[key]
    except ValueError:                          # pickled objects, refused with allow_pickle=False
        raise KeypointError(path, f"'{key}' holds Python objects, which are not read: save numbers "
                                  "(keypoints) and a string (format)") from None


def _npz_scalar(z, key: str, path: Path, cast):
    if key not in z.files:
        return None
    try:
        v = cast(np.asarray(z[key]).reshape(-1)[0])
    except (ValueError, TypeError, IndexError):
        raise KeypointError(path, f"'{key}' is not a single number") from None
    if not v > 0 or (isinstance(v, float) and not math.isfinite(v)):
        raise KeypointError(path, f"'{key}' must be positive, got {v}")
    return v


def _read_npz(path: Path) -> _Raw:
    # numpy reads a file that is not a zip archive as a pickle, and its error then suggests
    # allow_pickle: name what the file is instead
    if path.is_file() and not zipfile.is_zipfile(path):
        raise KeypointError(path, "not an .npz file (no zip archive of arrays)")
    try:
        z = np.load(path, allow_pickle=False)
    except (zipfile.BadZipFile, ValueError, OSError) as e:
        raise KeypointError(path, f"not a readable .npz ({e})") from None
    with z:
        for key in ("keypoints", "format"):
            if key not in z.files:
                raise KeypointError(path, f"missing array '{key}' (has: {', '.join(z.files) or 'none'})")
        named = _npz_array(z, "format", path)
        fmt = str(np.asarray(named).reshape(-1)[0]) if named.size else ""
        if fmt not in FORMATS:
            raise KeypointError(path, f"unknown format {fmt!r}; expected one of {', '.join(FORMATS)}")
        kp, K = _npz_array(z, "keypoints", path), load_format(fmt).num_keypoints
        if kp.ndim not in (3, 4) or kp.shape[-2:] != (K, 3) or kp.dtype.kind not in "fiu":
            raise KeypointError(path, f"keypoints must be numbers of shape (T, {K}, 3) or (P, T, {K}, 3) "
                                      f"for {fmt}, got {kp.dtype} {tuple(kp.shape)}")
        kp = _as_people(kp.reshape(-1, K, 3), K, path).reshape(kp.shape if kp.ndim == 4 else (1, *kp.shape))
        fps, w, h = (_npz_scalar(z, "fps", path, float), _npz_scalar(z, "width", path, int),
                     _npz_scalar(z, "height", path, int))
    frames = [kp[:, t] for t in range(kp.shape[1])]
    ids = [list(range(kp.shape[0])) for _ in frames]
    return _Raw(frames, fmt, ids=ids, fps=fps, width=w, height=h)


# ----------------------------------------------------------------------------------------------
# tracking

def _visible(a: np.ndarray) -> np.ndarray:
    return a[..., 2] > 0


def _bbox_size(a: np.ndarray, vis: np.ndarray) -> float:
    """Diagonal of the visible keypoints' box. (K, 3), (K,) -> float."""
    p = a[vis, :2]
    return float(np.linalg.norm(p.max(0) - p.min(0))) if len(p) > 1 else 0.0


def _match_cost(pred: np.ndarray, pvis: np.ndarray, det: np.ndarray, size: float) -> float:
    """Mean distance of the keypoints visible in both (else of the visible means), in bbox sizes."""
    dvis = _visible(det)
    both = pvis & dvis
    if both.sum() >= 2:
        d = np.linalg.norm(pred[both, :2] - det[both, :2], axis=-1).mean()
    else:
        d = np.linalg.norm(pred[pvis, :2].mean(0) - det[dvis, :2].mean(0))
    return float(d / max(size, _bbox_size(det, dvis), 1e-6))


def track_people(frames: list[np.ndarray], cfg: TrackConfig = TrackConfig()) -> list[dict[int, np.ndarray]]:
    """Greedy frame-to-frame tracking. frames: per frame (n_t, K, 3) detections.

    Each track predicts its keypoints with a constant velocity of its mean position (so two people
    crossing keep their identities) and is matched to the cheapest detection under ``max_cost``;
    unmatched detections start tracks; tracks unseen for more than ``max_gap`` frames end.
    Returns tracks as {frame: (K, 3)}, in order of first appearance."""
    tracks: list[dict] = []  # each: last (K,3), vel (2,), t, size, seen {t: kp}
    for t, dets in enumerate(frames):
        dets = [d for d in dets if _visible(d).sum() >= cfg.min_visible]
        live = [k for k, tr in enumerate(tracks) if t - tr["t"] <= cfg.max_gap + 1]
        pairs = []
        for k in live:
            tr = tracks[k]
            pred = tr["last"].copy()
            pred[:, :2] += tr["vel"] * (t - tr["t"])
            pairs += [(_match_cost(pred, _visible(tr["last"]), d, tr["size"]), k, i) for i, d in enumerate(dets)]
        used_t, used_d = set(), set()
        for cost, k, i in sorted(pairs):
            if cost > cfg.max_cost or k in used_t or i in used_d:
                continue
            used_t.add(k), used_d.add(i)
            _update_track(tracks[k], dets[i], t)
        for i, d in enumerate(dets):
            if i not in used_d:
                tracks.append({"last": d, "vel": np.zeros(2), "t": t,
                               "size": _bbox_size(d, _visible(d)), "seen": {t: d}})
    return [tr["seen"] for tr in tracks]


def _update_track(tr: dict, det: np.ndarray, t: int) -> None:
    vis, lvis = _visible(det), _visible(tr["last"])
    both = vis & lvis
    if both.any():  # velocity from the keypoints seen in both, smoothed against jitter
        v = (det[both, :2] - tr["last"][both, :2]).mean(0) / (t - tr["t"])
        tr["vel"] = 0.5 * tr["vel"] + 0.5 * v
    size = _bbox_size(det, vis)
    tr["size"] = max(size, 0.5 * tr["size"])  # a partly hidden person keeps most of its size
    tr["last"], tr["t"], tr["seen"][t] = det, t, det


def _tracks_from_ids(frames: list[np.ndarray], ids: list[list[int]]) -> list[dict[int, np.ndarray]]:
    """Group detections by given track ids, in order of first appearance."""
    tracks: dict[int, dict] = {}
    for t, (dets, frame_ids) in enumerate(zip(frames, ids)):
        for d, i in zip(dets, frame_ids):
            if _visible(d).any():
                tracks.setdefault(i, {})[t] = d
    return list(tracks.values())


def _stack_tracks(tracks: list[dict[int, np.ndarray]], T: int, K: int, cfg: TrackConfig) -> np.ndarray:
    """Drop short tracks (keeping at least the longest) and stack to (P, T, K, 3)."""
    min_frames = min(cfg.min_frames, T)
    keep = [tr for tr in tracks if len(tr) >= min_frames] or sorted(tracks, key=len)[-1:]
    out = np.zeros((len(keep), T, K, 3))
    for p, tr in enumerate(keep):
        for t, kp in tr.items():
            out[p, t] = kp
    return out


# ----------------------------------------------------------------------------------------------
# entry points

def _normalised(frames: list[np.ndarray]) -> bool:
    """All visible coordinates within [-1, 1]: normalised image coordinates, not pixels."""
    vis = [f[_visible(f)][:, :2] for f in frames if len(f)]
    vis = np.concatenate(vis) if vis else np.zeros((0, 2))
    return len(vis) > 0 and bool((np.abs(vis) <= 1.0).all())


def read_keypoints(path: str | Path, fps: float | None = None, image_size: tuple[int, int] | None = None,
                   track: TrackConfig = TrackConfig()) -> Keypoints:
    """Read any supported input (see module doc) into per-person tracks.

    fps overrides what the input says; image_size (width, height) overrides camera.json / the file
    and is needed to turn normalised coordinates into pixels. Raises KeypointError."""
    path = Path(path)
    if path.is_dir():
        yolo = not any(path.glob("*_keypoints.json")) and any(path.glob("*.txt"))
        raw = _read_yolo_folder(path) if yolo else _read_openpose_folder(path)
    elif not path.exists():
        raise KeypointError(path, "no such file or folder")
    elif path.suffix.lower() == ".json":
        raw = _read_json(path)
    elif path.suffix.lower() == ".npz":
        raw = _read_npz(path)
    else:
        raise KeypointError(path, "unsupported input; expected an OpenPose folder, a COCO or MMPose .json or a .npz")
    width, height = image_size if image_size is not None else (raw.width, raw.height)
    if raw.unit or (raw.unit is None and _normalised(raw.frames)):
        if width is None or height is None:
            raise KeypointError(path, "coordinates are normalised to [0, 1] but the image size is unknown "
                                      "(add camera.json with width and height, or pass the image size)")
        # [0, 1] (OpenPose --keypoint_scale 3, MediaPipe), or [-1, 1] (--keypoint_scale 4) where any is negative
        signed = not raw.unit and any(bool((f[_visible(f)][:, :2] < 0).any()) for f in raw.frames if len(f))
        for f in raw.frames:
            uv = (f[..., :2] + 1.0) / 2.0 if signed else f[..., :2]
            f[..., :2] = uv * np.array([width, height]) * _visible(f)[..., None]
    K = load_format(raw.format).num_keypoints
    tracks = _tracks_from_ids(raw.frames, raw.ids) if raw.ids is not None else track_people(raw.frames, track)
    if not tracks:
        raise KeypointError(path, "no person detected in any frame")
    data = torch.from_numpy(_stack_tracks(tracks, len(raw.frames), K, track)).float()
    return Keypoints(data, raw.format, fps if fps is not None else raw.fps,
                     None if width is None else int(width), None if height is None else int(height), str(path))


def write_openpose_folder(folder: str | Path, kp: Keypoints, camera: dict | None = None) -> None:
    """Write ``{t:06d}_keypoints.json`` per frame in OpenPose's layout (BODY_25 or COCO-18), plus
    ``camera.json`` (``camera``, else width/height/fps from ``kp`` when known). Persons with no
    visible keypoint in a frame are left out of that frame."""
    if kp.format not in ("body25", "coco18"):
        raise ValueError(f"OpenPose folders hold body25 or coco18 keypoints, not {kp.format}")
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    data = kp.data.detach().cpu().double().numpy()
    for t in range(kp.frames):
        people = [{"person_id": [-1],
                   "pose_keypoints_2d": [round(float(v), 3) for v in data[p, t].reshape(-1)],
                   "face_keypoints_2d": [], "hand_left_keypoints_2d": [], "hand_right_keypoints_2d": [],
                   "pose_keypoints_3d": [], "face_keypoints_3d": [], "hand_left_keypoints_3d": [],
                   "hand_right_keypoints_3d": []}
                  for p in range(kp.persons) if _visible(data[p, t]).any()]
        (folder / f"{t:06d}_keypoints.json").write_text(json.dumps({"version": 1.3, "people": people}))
    if camera is None and kp.width is not None and kp.height is not None:
        camera = {"width": kp.width, "height": kp.height, **({"fps": kp.fps} if kp.fps else {})}
    if camera is not None:
        (folder / "camera.json").write_text(json.dumps(camera) + "\n")
