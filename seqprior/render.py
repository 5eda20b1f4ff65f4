"""Pictures with numpy only: stick-figure rasters, contact sheets, keypoint overlays, PNG and GIF writers.

Images are (H, W, 3) uint8; pixel (u, v) is column u, row v, pixel centres at integer coordinates.
"""
from __future__ import annotations

import importlib.util
import itertools
import struct
import zlib
from pathlib import Path

import numpy as np

from .motion import Motion
from .skeleton import PARENTS, SKELETON

BACKGROUND = (245, 245, 240)
LEFT, RIGHT, CENTRE = (40, 110, 220), (220, 70, 40), (60, 60, 60)
OVERLAY_CENTRE = (200, 200, 200)   # the centre joints on the overlay's dark background


class RenderError(ValueError):
    pass


def _np(x) -> np.ndarray:
    """Tensor or array-like -> float64 numpy."""
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x, dtype=np.float64)


def side_colors(names=SKELETON.names) -> np.ndarray:
    """(J, 3) uint8: left joints blue, right joints red, the rest grey (so left/right swaps show)."""
    return np.array([LEFT if n.startswith("left") else RIGHT if n.startswith("right") else CENTRE for n in names],
                    dtype=np.uint8)


def overlay_colors(joints: int) -> np.ndarray:
    """(joints, 3) uint8 for ``joints`` = P skeletons stacked (``side_colors`` per person, the centre
    light for a dark background), or one light colour (1, 3) for any other joint count."""
    persons, rest = divmod(joints, len(PARENTS))
    if rest or not persons:
        return np.array([OVERLAY_CENTRE], np.uint8)
    colors = side_colors()
    colors[(colors == CENTRE).all(-1)] = OVERLAY_CENTRE
    return np.tile(colors, (persons, 1))


def draw_line(canvas: np.ndarray, p0, p1, color, thickness: float = 2.0) -> np.ndarray:
    """Paint, in place, the pixels within thickness/2 of the segment p0-p1 ((2,) pixels). A zero-length
    segment is a disc, so this is also the circle raster. Non-finite endpoints draw nothing."""
    H, W, _ = canvas.shape
    p0, p1 = np.asarray(p0, np.float64), np.asarray(p1, np.float64)
    if not (np.isfinite(p0).all() and np.isfinite(p1).all()):
        return canvas
    r = max(float(thickness), 1.0) / 2
    lo = np.floor(np.minimum(p0, p1) - r).astype(int).clip(0, [W - 1, H - 1])
    hi = np.ceil(np.maximum(p0, p1) + r).astype(int).clip(0, [W - 1, H - 1])
    ys, xs = np.mgrid[lo[1]:hi[1] + 1, lo[0]:hi[0] + 1]
    d = p1 - p0
    t = ((xs - p0[0]) * d[0] + (ys - p0[1]) * d[1]) / max(d @ d, 1e-12)
    t = t.clip(0, 1)
    mask = (xs - p0[0] - t * d[0]) ** 2 + (ys - p0[1] - t * d[1]) ** 2 <= r * r
    canvas[ys[mask], xs[mask]] = color
    return canvas


def draw_circle(canvas: np.ndarray, center, radius: float, color) -> np.ndarray:
    return draw_line(canvas, center, center, color, 2 * radius)


def draw_skeleton_2d(canvas: np.ndarray, pts, parents=PARENTS, color=CENTRE, thickness: float = 2.0) -> np.ndarray:
    """Bones and joint dots, in place. pts (J, 2) pixels (NaN = missing); color (3,) or (J, 3) per joint
    (bone j takes joint j's colour)."""
    pts = _np(pts)
    colors = np.broadcast_to(np.asarray(color, np.uint8), (len(pts), 3))
    for j, p in enumerate(parents):
        if p >= 0:
            draw_line(canvas, pts[p], pts[j], colors[j], thickness)
    for j in range(len(pts)):
        draw_circle(canvas, pts[j], thickness, colors[j])
    return canvas


def tile(images: list[np.ndarray], cols: int, pad: int = 2, bg=(200, 200, 200)) -> np.ndarray:
    """Grid of equal-size images, row-major, ``pad`` pixels apart."""
    h, w, _ = images[0].shape
    rows = -(-len(images) // cols)
    out = np.full((rows * (h + pad) - pad, cols * (w + pad) - pad, 3), bg, np.uint8)
    for i, img in enumerate(images):
        r, c = divmod(i, cols)
        out[r * (h + pad):r * (h + pad) + h, c * (w + pad):c * (w + pad) + w] = img
    return out


def _figure_cell(pos: np.ndarray, t: int, cell: int, view: str) -> np.ndarray:
    """One frame of one motion, orthographic. pos (T, J, 3) world joints; the scale and the ground
    (lowest joint of the clip minus the sole) are shared by all frames of the clip."""
    h = -pos[..., 0] if view == "camera" else pos[..., 2]   # the camera's right is world -X
    ground = pos[..., 1].min() - SKELETON.sole_height
    ppm = 0.8 * cell / max(pos[..., 1].max() - ground, 0.5)  # pixels per metre
    base = 0.92 * cell
    uv = np.stack([cell / 2 + (h[t] - h[t, 0]) * ppm, base - (pos[t, :, 1] - ground) * ppm], -1)
    img = np.full((cell, cell, 3), BACKGROUND, np.uint8)
    draw_line(img, (0, base), (cell - 1, base), (150, 150, 150), 1)
    return draw_skeleton_2d(img, uv, PARENTS, side_colors(), max(cell / 80, 1.5))


def _keypoint_cell(kp: np.ndarray, image_size: tuple[int, int], cell: int) -> np.ndarray:
    """2D observations of one frame: kp (K, 3) pixels + confidence, the image fitted into the cell."""
    W, H = image_size
    s = cell / max(W, H)
    off = np.array([(cell - W * s) / 2, (cell - H * s) / 2])
    img = np.full((cell, cell, 3), (40, 40, 40), np.uint8)
    img[int(off[1]):int(off[1] + H * s), int(off[0]):int(off[0] + W * s)] = (70, 70, 70)   # the image area
    for x, y, c in kp:
        if c > 0:
            draw_circle(img, np.array([x, y]) * s + off, max(cell / 100, 1.0), (80 + 175 * min(c, 1.0), 220, 80))
    return img


def contact_sheet(motions: Motion, n_frames: int = 6, kp2d=None, image_size: tuple[int, int] | None = None,
                  cell: int = 160, view: str = "camera") -> np.ndarray:
    """One row per motion, ``n_frames`` evenly spaced frames as stick figures (left blue, right red) over
    the ground line. view "camera": the X-Y plane as the camera sees it; "side": Z-Y (seen from -X).
    kp2d (B, T, K, 3) pixels adds the 2D observations of the same frames as a second panel on the right;
    image_size (W, H) defaults to the keypoints' extent. Returns (H, W, 3) uint8."""
    if view not in ("camera", "side"):
        raise RenderError(f"contact_sheet: view must be 'camera' or 'side', got {view!r}")
    pos = _np(motions.fk()[0])                                       # (B, T, J, 3)
    B, T, _, _ = pos.shape
    frames = np.linspace(0, T - 1, min(n_frames, T)).round().astype(int)
    cells = []
    if kp2d is not None:
        kp2d = _np(kp2d)
        image_size = image_size or tuple(np.ceil(np.nanmax(kp2d[..., :2], axis=(0, 1, 2)) * 1.02).astype(int))
    for b in range(B):
        cells += [_figure_cell(pos[b], t, cell, view) for t in frames]
        if kp2d is not None:
            cells += [_keypoint_cell(kp2d[b, t], image_size, cell) for t in frames]
    return tile(cells, len(frames) * (1 if kp2d is None else 2))


def view_box(points: np.ndarray, width: int, height: int, margin: float = 0.12) -> tuple[float, float, float, float]:
    """The part of the image a preview shows: the box around every finite point (N, 2) in pixels, grown
    by ``margin`` of its longer side on each side (a person is often a small part of the frame, and a
    skeleton may reach past the image's edge); the whole image when there are no points.
    -> (x0, y0, w, h) pixels."""
    pts = points[np.isfinite(points).all(-1)]
    if len(pts) == 0:
        return 0.0, 0.0, float(width), float(height)
    lo, hi = pts.min(0), pts.max(0)
    pad = margin * max(float((hi - lo).max()), 1.0)
    lo, hi = lo - pad, hi + pad
    return float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])


def render_overlay_frames(joints_uv, kp, width: int, height: int, parents=PARENTS,
                          max_side: int = 480, crop: bool = True, times=None) -> list[np.ndarray]:
    """Projected skeleton over the input keypoints, one image per frame, scaled so the longer side is
    ``max_side`` (never enlarged more than 4 x); ``crop``: of the part of the image the person uses over
    the whole clip (``view_box``; one box for every frame, so an animation does not jump), else of the
    whole image (never enlarged). joints_uv (T, J, 2) pixels, kp (T, K, 3) pixels + confidence (0 = missing).
    ``times``: only these frames (the box still from the whole clip). A list; ``iter_overlay_frames``
    yields them one at a time instead."""
    return list(iter_overlay_frames(joints_uv, kp, width, height, parents, max_side, crop, times))


def iter_overlay_frames(joints_uv, kp, width: int, height: int, parents=PARENTS, max_side: int = 480,
                        crop: bool = True, times=None):
    """``render_overlay_frames`` one frame at a time (a long clip's frames need not all be in memory)."""
    uv, kp = _np(joints_uv), _np(kp)
    if crop:
        x0, y0, w, h = view_box(np.concatenate([uv.reshape(-1, 2), kp[kp[..., 2] > 0][:, :2]]), width, height)
        s = min(4.0, max_side / max(w, h))
    else:
        x0, y0, w, h = 0.0, 0.0, float(width), float(height)
        s = min(1.0, max_side / max(w, h))
    size = (max(int(round(h * s)), 1), max(int(round(w * s)), 1), 3)
    off = np.array([x0, y0])                                                   # image pixels -> canvas
    colors = overlay_colors(uv.shape[1])
    for t in (range(len(uv)) if times is None else times):
        img = np.full(size, (30, 30, 30), np.uint8)
        for x, y, c in kp[t]:
            if c > 0:
                draw_circle(img, (np.array([x, y]) - off) * s, 3, (250, 210, 60))
        yield draw_skeleton_2d(img, (uv[t] - off) * s, parents, colors, 2)


def write_png(path, img: np.ndarray) -> None:
    """Minimal PNG writer: 8-bit RGB, no filtering, one zlib IDAT chunk."""
    img = np.ascontiguousarray(img, np.uint8)
    if img.ndim != 3 or img.shape[2] != 3:
        raise RenderError(f"{path}: write_png needs an (H, W, 3) image, got {img.shape}")
    H, W, _ = img.shape
    raw = np.concatenate([np.zeros((H, 1), np.uint8), img.reshape(H, W * 3)], 1)   # filter byte 0 per row

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", W, H, 8, 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw.tobytes(), 6)) + chunk(b"IEND", b""))
    Path(path).write_bytes(png)


def _palette_332() -> np.ndarray:
    """(256, 3) uint8 palette: 3 bits red, 3 green, 2 blue."""
    i = np.arange(256)
    return np.stack([(i >> 5) * 255 // 7, ((i >> 2) & 7) * 255 // 7, (i & 3) * 255 // 3], 1).astype(np.uint8)


def _lzw(index: np.ndarray, min_size: int = 8) -> bytes:
    """GIF's variable-width LZW of an image's palette indices (codes of 9 to 12 bits, least significant
    bit first, a clear code when the table is full), in 255-byte sub-blocks. A preview's dark background
    and thin lines compress 10-50 x against literal codes."""
    clear, end = 1 << min_size, (1 << min_size) + 1
    data = index.ravel().tobytes()
    out, acc, nbits, size = bytearray(), 0, 0, min_size + 1

    def emit(code: int) -> None:
        nonlocal acc, nbits
        acc |= code << nbits
        nbits += size
        while nbits >= 8:
            out.append(acc & 0xFF)
            acc >>= 8
            nbits -= 8

    table, next_code = {}, end + 1
    emit(clear)
    prefix = data[0]
    for byte in data[1:]:
        key = prefix << 8 | byte
        code = table.get(key)
        if code is not None:
            prefix = code
            continue
        emit(prefix)
        if next_code < 4096:
            table[key] = next_code
            next_code += 1
            if next_code > 1 << size and size < 12:   # the decoder, a code behind, widens one code later
                size += 1
        else:                                          # table full: start again
            emit(clear)
            table, next_code, size = {}, end + 1, min_size + 1
        prefix = byte
    emit(prefix)
    emit(end)
    if nbits:
        out.append(acc & 0xFF)
    data = bytes(out)
    blocks = b"".join(bytes([len(data[i:i + 255])]) + data[i:i + 255] for i in range(0, len(data), 255))
    return bytes([min_size]) + blocks + b"\x00"


def write_gif(path, frames, fps: float) -> None:
    """Animated GIF89a (looping), colours quantised to a fixed 3-3-2 palette. ``frames``: any iterable
    of (H, W, 3) images, written to the file as they come."""
    frames = iter(frames)
    first = next(frames, None)
    if first is None:
        raise RenderError(f"{path}: no frames to write")
    H, W, _ = first.shape
    delay = max(int(round(100 / fps)), 2)                                     # hundredths of a second
    prev = None
    with open(path, "wb") as out:
        out.write(b"GIF89a" + struct.pack("<HHBBB", W, H, 0xF7, 0, 0) + _palette_332().tobytes()
                  + b"\x21\xff\x0bNETSCAPE2.0\x03\x01\x00\x00\x00")                # loop forever
        for f in itertools.chain([first], frames):
            if f.shape != (H, W, 3):
                raise RenderError(f"{path}: GIF frames must all be {H}x{W}x3, got {f.shape}")
            f = f.astype(np.uint8)
            index = (f[..., 0] >> 5).astype(np.uint8) << 5 | (f[..., 1] >> 5) << 2 | f[..., 2] >> 6
            y0, y1, x0, x1 = _changed_box(prev, index)
            # disposal 1 (keep): each frame after the first draws only the box where it differs
            out.write(b"\x21\xf9\x04\x04" + struct.pack("<H", delay) + b"\x00\x00"
                      + b"\x2c" + struct.pack("<HHHHB", x0, y0, x1 - x0, y1 - y0, 0)
                      + _lzw(np.ascontiguousarray(index[y0:y1, x0:x1])))
            prev = index
        out.write(b"\x3b")


def _changed_box(prev: np.ndarray | None, index: np.ndarray) -> tuple[int, int, int, int]:
    """(y0, y1, x0, x1) of the pixels where ``index`` (H, W) differs from ``prev`` (all of it for the first
    frame; one pixel where nothing changed)."""
    H, W = index.shape
    if prev is None:
        return 0, H, 0, W
    changed = index != prev
    rows, cols = np.nonzero(changed.any(1))[0], np.nonzero(changed.any(0))[0]
    if len(rows) == 0:
        return 0, 1, 0, 1
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


MP4_MODULES = ("imageio", "imageio_ffmpeg")


def check_animation_writer(path) -> None:
    """Before any work: what ``write_animation`` needs for ``path`` is installed (RenderError if not)."""
    if Path(path).suffix.lower() == ".mp4" and not all(importlib.util.find_spec(m) for m in MP4_MODULES):
        raise RenderError(f"{path}: .mp4 needs imageio and ffmpeg (pip install imageio imageio-ffmpeg)")


def sheet_times(T: int, n_sheet: int = 6) -> np.ndarray:
    """The frames a .png contact sheet of a T-frame clip shows: ``n_sheet`` evenly spaced (all if fewer)."""
    return np.linspace(0, T - 1, min(n_sheet, T)).round().astype(int)


def write_animation(path, frames, fps: float = 30.0, n_sheet: int = 6) -> None:
    """.png: a contact sheet of ``n_sheet`` evenly spaced frames (``sheet_times``); .gif: animated GIF
    (no dependency); .mp4: needs imageio with its ffmpeg plugin. ``frames``: a list, or for .gif and
    .mp4 any iterable (written as it comes)."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext == ".png":
        frames = list(frames)
        if not frames:
            raise RenderError(f"{path}: no frames to write")
        write_png(path, tile([frames[i] for i in sheet_times(len(frames), n_sheet)], min(n_sheet, len(frames))))
    elif ext == ".gif":
        write_gif(path, frames, fps)
    elif ext == ".mp4":
        check_animation_writer(path)
        import imageio.v2 as imageio
        with imageio.get_writer(path, fps=fps) as writer:
            for f in frames:
                writer.append_data(f)
    else:
        raise RenderError(f"{path}: unsupported animation format {ext!r} (use .png, .gif or .mp4)")
