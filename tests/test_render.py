import struct
import zlib

import numpy as np
import pytest
import torch

from seqprior import Camera, Motion
from seqprior import render as rd
from seqprior.rotations import axis_angle_to_matrix


def _decode_png(data: bytes) -> np.ndarray:
    """Independent reader for what write_png promises: 8-bit RGB, filter 0, IDAT chunks."""
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, chunks = 8, {}
    while pos < len(data):
        n, kind = struct.unpack(">I4s", data[pos:pos + 8])
        body = data[pos + 8:pos + 8 + n]
        assert struct.unpack(">I", data[pos + 8 + n:pos + 12 + n])[0] == zlib.crc32(kind + body)
        chunks[kind] = chunks.get(kind, b"") + body
        pos += 12 + n
    W, H, depth, ctype = struct.unpack(">IIBB", chunks[b"IHDR"][:10])
    assert (depth, ctype) == (8, 2) and b"IEND" in chunks
    raw = np.frombuffer(zlib.decompress(chunks[b"IDAT"]), np.uint8).reshape(H, 1 + 3 * W)
    assert (raw[:, 0] == 0).all()
    return raw[:, 1:].reshape(H, W, 3)


def test_png_roundtrip(tmp_path):
    img = np.random.default_rng(0).integers(0, 256, (17, 29, 3)).astype(np.uint8)
    rd.write_png(tmp_path / "a.png", img)
    data = (tmp_path / "a.png").read_bytes()
    assert struct.unpack(">II", data[16:24]) == (29, 17)                 # IHDR width, height
    np.testing.assert_array_equal(_decode_png(data), img)


def test_draw_line_and_circle_pixels():
    c = np.zeros((20, 30, 3), np.uint8)
    rd.draw_line(c, (2, 5), (25, 5), (255, 0, 0), thickness=1)
    assert (c[5, 2:26, 0] == 255).all() and c[5, 27, 0] == 0 and c[4].sum() == 0 and c[6].sum() == 0
    rd.draw_circle(c, (10, 14), 3, (0, 255, 0))
    assert c[14, 10, 1] == 255 and c[14, 13, 1] == 255 and c[14, 14, 1] == 0 and c[17, 10, 1] == 255
    rd.draw_line(c, (-50, -50), (-40, -40), (9, 9, 9), 3)                # fully outside: nothing
    rd.draw_line(c, (np.nan, 0), (3, 3), (9, 9, 9), 3)
    assert not (c == 9).any()


def test_draw_skeleton_2d_marks_bones():
    c = np.zeros((40, 40, 3), np.uint8)
    pts = np.array([[20.0, 5.0], [20.0, 35.0], [5.0, 20.0]])
    rd.draw_skeleton_2d(c, pts, (-1, 0, 0), color=(200, 100, 50), thickness=1)
    assert (c[5:36, 20] == (200, 100, 50)).all()                          # bone 0 -> 1, vertical
    assert (c[np.arange(6, 20), 20 - (np.arange(6, 20) - 5)] == (200, 100, 50)).all()  # diagonal bone 0 -> 2
    assert c[30, 5].sum() == 0


def _motion(B=2, T=12):
    g = torch.Generator().manual_seed(1)
    rot = axis_angle_to_matrix(0.3 * torch.randn(B, T, 22, 3, generator=g))
    return Motion(torch.tensor([0.0, -0.7, 4.0]) + 0.1 * torch.randn(B, T, 3, generator=g), rot,
                  torch.zeros(B, T, 4))


def test_contact_sheet_shape_and_content():
    m = _motion()
    sheet = rd.contact_sheet(m, n_frames=4, cell=64)
    assert sheet.shape == (2 * 64 + 2, 4 * 64 + 3 * 2, 3)
    assert (np.abs(sheet.astype(int) - rd.BACKGROUND).sum(-1) > 0).mean() > 0.02   # figures drawn
    kp = torch.rand(2, 12, 17, 3) * torch.tensor([640.0, 480.0, 1.0])
    both = rd.contact_sheet(m, n_frames=4, kp2d=kp, image_size=(640, 480), cell=64, view="side")
    assert both.shape == (2 * 64 + 2, 8 * 64 + 7 * 2, 3)
    with pytest.raises(rd.RenderError, match="view"):
        rd.contact_sheet(m, view="top")


def test_overlay_frames_and_animation_files(tmp_path):
    m = _motion(B=1, T=5)
    cam = Camera.from_image(640, 480)
    uv, _ = cam.project(m.fk()[0][0])
    kp = torch.cat([uv[:, :17], torch.ones(5, 17, 1)], -1)
    frames = rd.render_overlay_frames(uv, kp, 640, 480, max_side=320, crop=False)
    assert len(frames) == 5 and frames[0].shape == (240, 320, 3)
    rd.write_animation(tmp_path / "a.gif", frames, fps=10)
    data = (tmp_path / "a.gif").read_bytes()
    assert data[:6] == b"GIF89a" and data[-1:] == b"\x3b"
    assert struct.unpack("<HH", data[6:10]) == (320, 240)
    rd.write_animation(tmp_path / "a.png", frames)
    assert _decode_png((tmp_path / "a.png").read_bytes()).shape == (240, 5 * 320 + 4 * 2, 3)
    with pytest.raises(rd.RenderError, match="unsupported"):
        rd.write_animation(tmp_path / "a.avi", frames)


def test_overlay_crops_to_the_person_with_one_box_for_the_clip():
    uv = torch.tensor([[[100.0, 200.0], [140.0, 300.0]], [[120.0, 210.0], [160.0, 320.0]]])   # (T, J, 2)
    kp = torch.tensor([[[90.0, 190.0, 1.0]], [[500.0, 900.0, 0.0]]])                       # a missing one far off
    x0, y0, w, h = rd.view_box(np.concatenate([uv.reshape(-1, 2).numpy(), kp[kp[..., 2] > 0][:, :2].numpy()]), 1920, 1080)
    pad = 0.12 * 130                                                                         # longer side 320 - 190
    assert np.allclose([x0, y0, w, h], [90 - pad, 190 - pad, 70 + 2 * pad, 130 + 2 * pad])
    frames = rd.render_overlay_frames(uv, kp, 1920, 1080, parents=[-1, 0], max_side=200)
    assert len(frames) == 2 and frames[0].shape == (200, round((70 + 2 * pad) * 200 / (130 + 2 * pad)), 3)
    assert (frames[0] != frames[0][0, 0]).any(axis=-1).mean() > 0.01                        # the person is drawn
    assert rd.view_box(np.full((3, 2), np.nan), 640, 480) == (0.0, 0.0, 640.0, 480.0)       # nothing: whole image


def test_gif_decodes_to_quantised_frames(tmp_path):
    Image = pytest.importorskip("PIL.Image")                              # an independent decoder
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (37, 53, 3)).astype(np.uint8) for _ in range(3)]
    rd.write_gif(tmp_path / "b.gif", frames, fps=10)
    gif = Image.open(tmp_path / "b.gif")
    assert gif.n_frames == 3
    for k, f in enumerate(frames):
        gif.seek(k)
        f = f.astype(int)
        index = (f[..., 0] >> 5) << 5 | (f[..., 1] >> 5) << 2 | f[..., 2] >> 6
        np.testing.assert_array_equal(np.array(gif.convert("RGB")), rd._palette_332()[index])


def test_gif_lzw_and_changed_boxes_decode_exactly(tmp_path):
    """Real LZW (the table fills and clears on a large noisy frame) and frames that draw only the box
    where they changed (a dot moving on a still background, a frame that does not change) decode, by an
    independent reader, to every frame as given."""
    Image = pytest.importorskip("PIL.Image")
    rng = np.random.default_rng(1)
    bg = np.full((120, 160, 3), 30, np.uint8)
    frames = [rng.integers(0, 256, (120, 160, 3)).astype(np.uint8)]          # 19 200 noisy pixels
    for k in range(4):
        f = bg.copy()
        f[20 + 10 * k:30 + 10 * k, 40 + 15 * k:50 + 15 * k] = (250, 210, 60)
        frames += [f, f.copy()] if k == 2 else [f]
    rd.write_gif(tmp_path / "c.gif", frames, fps=25)
    gif = Image.open(tmp_path / "c.gif")
    assert gif.n_frames == len(frames)
    for k, f in enumerate(frames):
        gif.seek(k)
        f = f.astype(int)
        index = (f[..., 0] >> 5) << 5 | (f[..., 1] >> 5) << 2 | f[..., 2] >> 6
        np.testing.assert_array_equal(np.array(gif.convert("RGB")), rd._palette_332()[index])
    literal = sum(f.shape[0] * f.shape[1] * 9 / 8 for f in frames)
    assert (tmp_path / "c.gif").stat().st_size < 0.4 * literal              # the still frames cost little


def test_overlay_draws_every_person_in_side_colours_and_the_centre_light():
    m = _motion(B=1, T=2)
    cam = Camera.from_image(640, 480)
    uv, _ = cam.project(m.fk()[0][0])                                             # (T, 22, 2)
    two = torch.cat([uv - torch.tensor([120.0, 0.0]), uv + torch.tensor([120.0, 0.0])], 1)   # (T, 44, 2)
    J = uv.shape[1]
    parents = [p + J * i if p >= 0 else -1 for i in range(2) for p in rd.PARENTS]
    kp = torch.zeros(2, 1, 3)
    img = rd.render_overlay_frames(two, kp, 640, 480, parents=parents, max_side=320, crop=False)[0]
    half = img.shape[1] // 2
    for side in (img[:, :half], img[:, half:]):                                  # each person on its half
        for color in (rd.LEFT, rd.RIGHT, rd.OVERLAY_CENTRE):
            assert (side == np.array(color, np.uint8)).all(-1).any(), color
