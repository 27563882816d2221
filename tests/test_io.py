"""graspsel.io: image and camera reading, atomic writes with ordinary permissions, strict JSON."""

from __future__ import annotations

import json
import os
import stat
import struct
import zlib

import numpy as np
import pytest

from graspsel import _png
from graspsel.io import (
    atomic_write,
    check_output,
    dumps,
    read_array,
    read_camera_file,
    read_image,
    write_json,
)

CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}


def _chunk(kind: bytes, body: bytes) -> bytes:
    return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body))


def _filter_row(kind: int, row: np.ndarray, prev: np.ndarray, bpp: int) -> np.ndarray:
    """The PNG filter of one row, written from the specification's formulas on whole rows."""
    x = row.astype(np.int64)
    b = prev.astype(np.int64)
    a = np.concatenate([np.zeros(bpp, np.int64), x[:-bpp]])
    c = np.concatenate([np.zeros(bpp, np.int64), b[:-bpp]])
    if kind == 0:
        pred = np.zeros_like(x)
    elif kind == 1:
        pred = a
    elif kind == 2:
        pred = b
    elif kind == 3:
        pred = (a + b) // 2
    else:
        p = a + b - c
        pa, pb, pc = np.abs(p - a), np.abs(p - b), np.abs(p - c)
        pred = np.where((pa <= pb) & (pa <= pc), a, np.where(pb <= pc, b, c))
    return ((x - pred) % 256).astype(np.uint8)


def encode_png(samples: np.ndarray, color_type: int, bit_depth: int, *, filters=(0,),
               palette: np.ndarray | None = None, interlace: int = 0) -> bytes:
    """A PNG of ``samples`` (H, W) or (H, W, C), cycling the row filters given."""
    h, w = samples.shape[:2]
    ch = CHANNELS[color_type]
    flat = samples.reshape(h, w * ch).astype(np.uint32)
    if bit_depth == 16:
        rows = flat.astype(">u2").view(np.uint8).reshape(h, -1)
    elif bit_depth == 8:
        rows = flat.astype(np.uint8)
    else:
        per = 8 // bit_depth
        pad = (-flat.shape[1]) % per
        padded = np.concatenate([flat, np.zeros((h, pad), np.uint32)], axis=1)
        groups = padded.reshape(h, -1, per)
        shifts = bit_depth * np.arange(per - 1, -1, -1)
        rows = (groups << shifts).sum(axis=2).astype(np.uint8)
    bpp = max(1, ch * bit_depth // 8)
    raw = bytearray()
    prev = np.zeros(rows.shape[1], np.uint8)
    for y in range(h):
        kind = filters[y % len(filters)]
        raw.append(kind)
        raw += _filter_row(kind, rows[y], prev, bpp).tobytes()
        prev = rows[y]
    out = _png.SIGNATURE + _chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, bit_depth,
                                                       color_type, 0, 0, interlace))
    if palette is not None:
        out += _chunk(b"PLTE", palette.astype(np.uint8).tobytes())
    return out + _chunk(b"IDAT", zlib.compress(bytes(raw))) + _chunk(b"IEND", b"")


VOC = np.array([[0, 0, 0], [128, 0, 0], [0, 128, 0], [128, 128, 0]] + [[i, i, 255 - i]
               for i in range(4, 256)], np.uint8)


@pytest.mark.parametrize("color_type,bit_depth", [
    (0, 1), (0, 2), (0, 4), (0, 8), (0, 16), (2, 8), (2, 16), (3, 1), (3, 2), (3, 4), (3, 8),
    (4, 8), (4, 16), (6, 8), (6, 16)])
def test_png_decoder_reads_every_format_and_filter(color_type, bit_depth):
    rng = np.random.default_rng(color_type * 100 + bit_depth)
    h, w = 13, 11  # odd width: sub-byte rows end in padding bits
    ch = CHANNELS[color_type]
    shape = (h, w) if ch == 1 else (h, w, ch)
    # Smooth ramps plus noise, so that Average and Paeth predictions matter.
    ramp = (np.add.outer(np.arange(h), np.arange(w)) * 7) % (1 << bit_depth)
    samples = ((ramp.reshape(h, w, *([1] * (ch > 1))) + rng.integers(0, 3, shape))
               % (1 << bit_depth)).astype(np.uint16 if bit_depth == 16 else np.uint8)
    samples = samples.reshape(shape)
    data = encode_png(samples, color_type, bit_depth, filters=(0, 1, 2, 3, 4),
                      palette=VOC if color_type == 3 else None)
    got, header = _png.decode(data)
    assert (header.width, header.height, header.bit_depth) == (w, h, bit_depth)
    assert got.dtype == (np.uint16 if bit_depth == 16 else np.uint8)
    np.testing.assert_array_equal(got, samples)


def test_palette_png_is_read_as_its_indices(tmp_path):
    labels = np.zeros((20, 30), np.uint8)
    labels[5:9, 3:20] = 1
    labels[9:12, 3:20] = 2
    labels[0, :] = 255  # VOC's "void" border
    path = tmp_path / "voc.png"
    path.write_bytes(encode_png(labels, 3, 8, palette=VOC, filters=(0, 4)))
    np.testing.assert_array_equal(read_array(path, "--mask"), labels)
    np.testing.assert_array_equal(read_image(path, "--mask"), labels)


def test_opencv_and_builtin_readers_agree(tmp_path, monkeypatch):
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(1)
    images = {"grey": rng.integers(0, 255, (17, 23), dtype=np.uint8),
              "depth": rng.integers(0, 65535, (17, 23), dtype=np.uint16),
              "bgr": rng.integers(0, 255, (17, 23, 3), dtype=np.uint8)}
    for name, img in images.items():
        assert cv2.imwrite(str(tmp_path / f"{name}.png"), img)
    with_cv2 = {n: read_image(tmp_path / f"{n}.png", "x") for n in images}
    monkeypatch.setattr("graspsel.io._cv2_or_none", lambda: None)
    for n, img in images.items():
        np.testing.assert_array_equal(with_cv2[n], img)
        np.testing.assert_array_equal(read_image(tmp_path / f"{n}.png", "x"), img)


@pytest.mark.parametrize("damage,message", [
    (lambda d: d[:60], "truncated"),
    (lambda d: d[:40] + bytes([d[40] ^ 0xFF]) + d[41:], "CRC mismatch"),
    (lambda d: b"GIF89a" + d[6:], "bad signature"),
])
def test_corrupt_pngs_are_refused_with_the_argument_and_reason(tmp_path, damage, message):
    good = encode_png(np.arange(200, dtype=np.uint8).reshape(10, 20), 0, 8)
    path = tmp_path / "mask.png"
    path.write_bytes(damage(good))
    with pytest.raises(ValueError, match=rf"^--mask: .*mask\.png: not a readable PNG: .*{message}"):
        read_array(path, "--mask")


def test_bad_zlib_and_interlaced_pngs_are_refused(tmp_path):
    img = np.zeros((4, 4), np.uint8)
    good = encode_png(img, 0, 8)
    ihdr = good[8:33]
    bad = _png.SIGNATURE + ihdr + _chunk(b"IDAT", b"not zlib") + _chunk(b"IEND", b"")
    with pytest.raises(_png.PngError, match="corrupt"):
        _png.decode(bad)
    with pytest.raises(_png.PngError, match="interlaced"):
        _png.decode(encode_png(img, 0, 8, interlace=1))
    with pytest.raises(_png.PngError, match="PLTE"):
        _png.decode(encode_png(img, 3, 8))


def test_read_array_paths_and_channels(tmp_path, monkeypatch):
    with pytest.raises(FileNotFoundError, match=r"^--depth: .*nope\.png: no such file$"):
        read_array(tmp_path / "nope.png", "--depth")
    with pytest.raises(IsADirectoryError, match=r"^--depth: .*: is a directory"):
        read_array(tmp_path, "--depth")
    with pytest.raises(ValueError, match=r"^--depth: /dev/zero: is not a regular file$"):
        read_array("/dev/zero", "--depth")
    (tmp_path / "x.npy").write_bytes(b"\x93NUMPY garbage")
    with pytest.raises(ValueError, match=r"^--mask: .*x\.npy: not a readable \.npy"):
        read_array(tmp_path / "x.npy", "--mask")
    np.save(tmp_path / "obj.npy", np.zeros((2, 2, 2)))
    with pytest.raises(ValueError, match=r"expected a 2-D image, got shape \(2, 2, 2\)"):
        read_array(tmp_path / "obj.npy", "--mask")
    rgb = np.zeros((5, 6, 3), np.uint8)
    rgb[..., 0] = 1
    (tmp_path / "rgb.png").write_bytes(encode_png(rgb, 2, 8))
    with pytest.raises(ValueError, match="3 differing channels"):
        read_array(tmp_path / "rgb.png", "--mask")
    # Grey with alpha, as some editors save masks: the alpha is ignored, by either reader.
    ga = np.stack([np.arange(30, dtype=np.uint8).reshape(5, 6), np.full((5, 6), 255, np.uint8)],
                  axis=2)
    (tmp_path / "ga.png").write_bytes(encode_png(ga, 4, 8))
    np.testing.assert_array_equal(read_array(tmp_path / "ga.png", "--mask"), ga[..., 0])
    monkeypatch.setattr("graspsel.io._cv2_or_none", lambda: None)
    np.testing.assert_array_equal(read_array(tmp_path / "ga.png", "--mask"), ga[..., 0])
    monkeypatch.undo()
    grey3 = np.repeat(np.arange(30, dtype=np.uint8).reshape(5, 6, 1), 3, axis=2)
    (tmp_path / "grey3.png").write_bytes(encode_png(grey3, 2, 8))
    np.testing.assert_array_equal(read_array(tmp_path / "grey3.png", "--mask"), grey3[..., 0])


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their mode")
def test_unreadable_file_names_the_argument(tmp_path):
    path = tmp_path / "m.png"
    path.write_bytes(encode_png(np.zeros((2, 2), np.uint8), 0, 8))
    path.chmod(0)
    with pytest.raises(PermissionError, match=r"^--mask: .*: permission denied"):
        read_array(path, "--mask")


def test_permission_errors_name_the_argument_even_as_root(tmp_path, monkeypatch, capsys):
    # Root reads and writes anything, so the refusals are simulated where the OS would say no.
    from graspsel.cli import main

    path = tmp_path / "m.png"
    path.write_bytes(encode_png(np.zeros((2, 2), np.uint8), 0, 8))

    def denied(self):
        raise PermissionError(13, "Permission denied", str(self))

    monkeypatch.setattr(type(path), "read_bytes", denied)
    with pytest.raises(PermissionError, match=r"^--mask: .*m\.png: permission denied$"):
        read_array(path, "--mask")
    assert main(["select", "--mask", str(path), "--depth", str(path)]) == 2
    assert capsys.readouterr().err == f"graspsel select: error: --mask: {path}: permission denied\n"
    monkeypatch.undo()
    monkeypatch.setattr(os, "access", lambda p, mode: False)
    with pytest.raises(PermissionError, match=r"^--out: .*: permission denied \(cannot write in"):
        check_output(tmp_path / "new.json", "--out")
    with pytest.raises(PermissionError, match=r"^--out: .*m\.png: permission denied \(the file"):
        check_output(path, "--out")
    with pytest.raises(PermissionError) as info:
        write_json(path, {})
    assert info.value.filename == str(path)


def _camera(tmp_path, text):
    path = tmp_path / "cam.json"
    path.write_text(text if isinstance(text, str) else json.dumps(text))
    return path


def test_read_camera_file_flat_K_and_synth_meta_layouts(tmp_path):
    T = np.eye(4)
    T[:3, 3] = [0.1, 0.2, 0.3]
    flat = read_camera_file(_camera(tmp_path, {"fx": 500, "fy": 501, "cx": 320.5, "cy": 240,
                                               "depth_scale": 0.0001, "T_base_camera": T.tolist()}))
    c = flat.camera
    assert (c.fx, c.fy, c.cx, c.cy) == (500, 501, 320.5, 240)
    assert flat.depth_scale == 0.0001 and flat.size is None
    np.testing.assert_array_equal(flat.T_base_camera, T)
    k = read_camera_file(_camera(tmp_path, {"K": [[400, 0, 10], [0, 410, 20], [0, 0, 1]]}))
    assert (k.camera.fx, k.camera.fy, k.camera.cx, k.camera.cy) == (400, 410, 10, 20)
    assert k.T_base_camera is None and k.depth_scale is None
    meta = read_camera_file(_camera(tmp_path, {
        "name": "000000", "camera": {"fx": 600, "fy": 600, "cx": 8, "cy": 6, "width": 16,
                                     "height": 12},
        "depth_scale": 0.001, "T_base_camera": T.tolist(), "params": {"seed": 3}}))
    assert meta.camera.fx == 600 and meta.size == (16, 12) and meta.depth_scale == 0.001
    np.testing.assert_array_equal(meta.T_base_camera, T)


@pytest.mark.parametrize("content,message", [
    ("{not json", "not valid JSON"),
    ("[1, 2]", "must hold a JSON object"),
    ({"fx": 1, "cy": 2}, "fy, cx missing"),
    ({"camera": {"fx": 1, "fy": 1, "cx": 1}}, "camera.cy missing"),
    ({"fx": "500", "fy": 1, "cx": 1, "cy": 1}, 'fx must be a number, got "500"'),
    ({"fx": True, "fy": 1, "cx": 1, "cy": 1}, "fx must be a number, got true"),
    ('{"fx": NaN, "fy": 1, "cx": 1, "cy": 1}', "NaN is not valid JSON"),
    ({"K": [[1, 0, 1], [0, 1, 1]]}, "K must be a 3x3 list of lists, got a list of 2"),
    ({"K": [[1, 0, 1], [0, 1], [0, 0, 1]]}, r"K row 1 must hold 3 numbers, got a list of 2"),
    ({"fx": 1, "fy": 1, "cx": 1, "cy": 1, "T_base_camera": [[1, 0, 0, 0]] * 3 + [[0, 0, 1]]},
     "T_base_camera row 3 must hold 4 numbers"),
    ({"fx": 1, "fy": 1, "cx": 1, "cy": 1, "T_base_camera": [[1, 0, 0, "x"]] * 4},
     r"T_base_camera\[0\]\[3\] must be a number"),
    ({"fx": 1, "fy": 1, "cx": 1, "cy": 1, "depth_scale": "mm"}, "depth_scale must be a number"),
    ({"camera": {"fx": 1, "fy": 1, "cx": 1, "cy": 1, "width": 2.5, "height": 3}},
     "width and camera.height must be positive whole numbers"),
])
def test_read_camera_file_names_the_bad_field(tmp_path, content, message):
    with pytest.raises(ValueError, match=rf"^--camera: .*cam\.json: .*{message}"):
        read_camera_file(_camera(tmp_path, content), "--camera")


# ---------------------------------------------------------------------------------------------
# Writing


def _mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


@pytest.fixture
def umask():
    """Set the umask for one test and restore it."""
    old = os.umask(0o022)
    yield lambda m: os.umask(m)
    os.umask(old)


@pytest.mark.parametrize("mask", [0o022, 0o077, 0o002])
def test_new_files_get_the_mode_open_gives(tmp_path, umask, mask):
    umask(mask)
    with open(tmp_path / "plain", "w") as f:
        f.write("x")
    write_json(tmp_path / "a.json", {"a": 1})
    with atomic_write(tmp_path / "sub" / "b.bin") as f:
        f.write(b"x")
    assert _mode(tmp_path / "a.json") == _mode(tmp_path / "plain") == 0o666 & ~mask
    assert _mode(tmp_path / "sub" / "b.bin") == 0o666 & ~mask


def test_a_replaced_file_keeps_its_mode(tmp_path, umask):
    umask(0o077)
    path = tmp_path / "grasps.json"
    path.write_text("{}")
    path.chmod(0o640)
    write_json(path, {"new": True})
    assert json.loads(path.read_text()) == {"new": True}
    assert _mode(path) == 0o640


def test_writing_a_symlink_replaces_its_target_not_the_link(tmp_path):
    target = tmp_path / "real" / "out.json"
    target.parent.mkdir()
    target.write_text("{}")
    target.chmod(0o604)
    link = tmp_path / "link.json"
    link.symlink_to(target)
    write_json(link, [1, 2])
    assert link.is_symlink() and os.readlink(link) == str(target)
    assert json.loads(target.read_text()) == [1, 2]
    assert _mode(target) == 0o604
    # A dangling link is written through too, as open() would.
    dangling = tmp_path / "dangling.json"
    dangling.symlink_to(tmp_path / "real" / "new.json")
    write_json(dangling, {"x": 0})
    assert dangling.is_symlink() and json.loads((tmp_path / "real" / "new.json").read_text())
    # No temporary files are left anywhere.
    assert sorted(p.name for p in (tmp_path / "real").iterdir()) == ["new.json", "out.json"]


def test_failed_writes_leave_the_old_file_and_no_temporary(tmp_path):
    path = tmp_path / "r.json"
    path.write_text('{"old": 1}\n')
    with pytest.raises(RuntimeError):
        with atomic_write(path, "w") as f:
            f.write("partial")
            raise RuntimeError("interrupted")
    with pytest.raises(ValueError, match=r"^grasps\[0\]\.pose\[1\]: is NaN or infinite"):
        write_json(path, {"grasps": [{"pose": [0.0, float("inf")]}]})
    assert path.read_text() == '{"old": 1}\n'
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]


def test_unwritable_outputs_are_named(tmp_path):
    (tmp_path / "file").write_text("")
    with pytest.raises(IsADirectoryError, match=r"^--out: .*: is a directory"):
        check_output(tmp_path, "--out")
    with pytest.raises(NotADirectoryError, match=r"^--out: .*file/x\.json: .*file is not a dir"):
        check_output(tmp_path / "file" / "x.json", "--out")
    assert check_output(tmp_path / "new" / "deeper" / "x.json", "--out").name == "x.json"
    with pytest.raises(IsADirectoryError) as info:
        write_json(tmp_path, {})
    assert info.value.filename == str(tmp_path)
    with pytest.raises(NotADirectoryError) as info:
        write_json(tmp_path / "file" / "x.json", {})
    assert info.value.filename == str(tmp_path / "file" / "x.json")


def test_dumps_is_strict_json_with_numpy_values():
    text = dumps({"a": np.float32(0.5), "b": np.arange(3), "c": None, "d": np.int64(7)})
    assert json.loads(text) == {"a": 0.5, "b": [0, 1, 2], "c": None, "d": 7}
    for bad, where in [(float("nan"), "x"), ({"y": [1.0, -float("inf")]}, r"x\.y\[1\]"),
                       (np.array([[0.0, np.nan]]), r"x\[0\]\[1\]")]:
        with pytest.raises(ValueError, match=rf"^{where}: is NaN or infinite"):
            dumps({"x": bad})
    # What was written parses with a strict reader (no NaN/Infinity tokens).
    json.loads(dumps({"v": 1e308}), parse_constant=lambda c: pytest.fail(c))


def test_every_writer_gives_files_the_umask_mode(tmp_path, umask):
    """The writers that go through atomic_write: dataset files, results, pictures,
    checkpoints. (mkstemp alone would make them all 0600.)"""
    pytest.importorskip("scipy")
    pytest.importorskip("cv2")
    torch = pytest.importorskip("torch")
    from graspsel.checkpoint import default_normalization, save_checkpoint
    from graspsel.cli import main

    umask(0o027)
    data = tmp_path / "data"
    assert main(["synth", "--out", str(data), "--count", "1", "--size", "32", "48",
                 "--drape-steps", "2", "--no-progress"]) == 0
    written = [p for p in data.rglob("*") if p.is_file()]
    assert {p.relative_to(data).parts[0] for p in written} >= {"rgb", "depth", "label", "meta",
                                                              "train.txt", "test.txt",
                                                              "dataset.json"}
    assert {str(p.relative_to(data)): _mode(p) for p in written} == \
        {str(p.relative_to(data)): 0o640 for p in written}
    out, overlay = tmp_path / "g.json", tmp_path / "o.png"
    assert main(["select", "--mask", str(data / "label" / "000000.png"), "--depth",
                 str(data / "depth" / "000000.png"), "--out", str(out), "--overlay",
                 str(overlay)]) == 0
    assert (_mode(out), _mode(overlay)) == (0o640, 0o640)
    ckpt = tmp_path / "m.pt"
    save_checkpoint(ckpt, model_name="bifcnet", model_kwargs={},
                    state_dict={"w": torch.zeros(2)}, normalization=default_normalization())
    assert _mode(ckpt) == 0o640
    ckpt.chmod(0o600)
    save_checkpoint(ckpt, model_name="bifcnet", model_kwargs={},
                    state_dict={"w": torch.ones(2)}, normalization=default_normalization())
    assert _mode(ckpt) == 0o600


def test_json_is_written_only_through_the_strict_helpers():
    """graspsel.io.dumps/write_json are the one way to write JSON: a json.dump(s) elsewhere in
    the package must at least refuse NaN itself."""
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1] / "python" / "graspsel"
    loose = []
    for path in root.rglob("*.py"):
        if path.name == "io.py" and path.parent == root:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("dump", "dumps")
                    and getattr(node.func.value, "id", None) == "json"
                    and not any(k.arg == "allow_nan" for k in node.keywords)):
                loose.append(f"{path.relative_to(root)}:{node.lineno}")
    assert loose == [], f"use graspsel.io.dumps / write_json instead of json.dump at {loose}"
