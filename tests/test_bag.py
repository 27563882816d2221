"""ROS bags: RGB-D frames read back from bags written here, pairing, grasp poses into a bag."""

from __future__ import annotations

import json

import numpy as np
import pytest

import graspsel
from graspsel import bag as bagio
from graspsel.examples import collar_example

rosbags = pytest.importorskip("rosbags", reason="rosbags (the 'ros' extra) is not installed")
from rosbags.rosbag1 import Writer as Writer1  # noqa: E402
from rosbags.rosbag2 import StoragePlugin  # noqa: E402
from rosbags.rosbag2 import Writer as Writer2  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

SEC = 1_000_000_000
T0 = 1_700_000_000 * SEC
RGB_T, DEPTH_T, INFO_T = "/camera/color/image_raw", "/camera/depth/image_raw", "/camera/info"
H, W = 48, 64
K = np.array([[80.0, 0, 31.5], [0, 81.0, 23.5], [0, 0, 1]])


def frames_for(seed: int):
    rng = np.random.default_rng(seed)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = rng.integers(500, 1200, (H, W)).astype(np.uint16)
    depth[rng.random((H, W)) < 0.1] = 0
    return rgb, depth


def image_msg(t, stamp, array, encoding, *, pad=0, bigendian=False, ros1=False):
    """A sensor_msgs/Image with ``pad`` bytes at each row's end (step > width x bpp)."""
    h, w = array.shape[:2]
    if bigendian:
        array = array.astype(array.dtype.newbyteorder(">"))
    rows = array.reshape(h, -1).view(np.uint8)
    rows = np.concatenate([rows, np.full((h, pad), 7, np.uint8)], axis=1)
    header = header_of(t, stamp, "camera_color_optical_frame", ros1)
    return t["sensor_msgs/msg/Image"](header=header, height=h, width=w, encoding=encoding,
                                      is_bigendian=int(bigendian), step=rows.shape[1],
                                      data=rows.ravel())


def header_of(t, stamp, frame_id, ros1):
    time = t["builtin_interfaces/msg/Time"](sec=stamp // SEC, nanosec=stamp % SEC)
    if ros1:
        return t["std_msgs/msg/Header"](seq=0, stamp=time, frame_id=frame_id)
    return t["std_msgs/msg/Header"](stamp=time, frame_id=frame_id)


def info_msg(t, stamp, ros1):
    roi = t["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                do_rectify=False)
    fields = dict(header=header_of(t, stamp, "camera_color_optical_frame", ros1), height=H,
                  width=W, distortion_model="plumb_bob", binning_x=0, binning_y=0, roi=roi)
    P = np.hstack([K, np.zeros((3, 1))]).ravel()
    if ros1:
        fields.update(D=np.zeros(5), K=K.ravel(), R=np.eye(3).ravel(), P=P)
    else:
        fields.update(d=np.zeros(5), k=K.ravel(), r=np.eye(3).ravel(), p=P)
    return t["sensor_msgs/msg/CameraInfo"](**fields)


def write_bag(path, kind, depth_kind="16UC1", *, rgb_encoding="rgb8", lost_depth=(),
              offsets=None, depth_first=False):
    """Three RGB frames 100 ms apart; depth 5 ms later (``offsets``: per frame, ns), except
    frames in ``lost_depth``; one CameraInfo. Written depth-first with ``depth_first``.

    Returns the frames written: (rgb, depth) with depth in the bag's own units.
    """
    ros1 = kind == "ros1"
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    t = store.types
    if ros1:
        writer = Writer1(path)
    else:
        plugin = StoragePlugin.MCAP if kind == "mcap" else StoragePlugin.SQLITE3
        writer = Writer2(path, version=9, storage_plugin=plugin)
    ser = store.serialize_ros1 if ros1 else store.serialize_cdr
    frames = []
    with writer:
        img = writer.add_connection(RGB_T, "sensor_msgs/msg/Image", typestore=store)
        dep = writer.add_connection(DEPTH_T, "sensor_msgs/msg/Image", typestore=store)
        inf = writer.add_connection(INFO_T, "sensor_msgs/msg/CameraInfo", typestore=store)
        writer.write(inf, T0, ser(info_msg(t, T0, ros1), "sensor_msgs/msg/CameraInfo"))
        for i in range(3):
            rgb, depth = frames_for(i)
            if depth_kind == "32FC1":
                depth = np.where(depth > 0, depth / 1000.0, np.nan).astype(np.float32)
            frames.append((rgb, depth))
            stamp = T0 + i * SEC // 10
            enc_rgb = rgb[..., ::-1] if rgb_encoding == "bgr8" else rgb
            m_rgb = image_msg(t, stamp, enc_rgb, rgb_encoding, pad=3, ros1=ros1)
            msgs = [(img, stamp + 1000, ser(m_rgb, "sensor_msgs/msg/Image"))]
            if i not in lost_depth:
                dstamp = stamp + (offsets[i] if offsets else 5_000_000)
                m_dep = image_msg(t, dstamp, depth, depth_kind, pad=2,
                                  bigendian=(i == 1), ros1=ros1)
                msgs.append((dep, dstamp + 1000, ser(m_dep, "sensor_msgs/msg/Image")))
            if depth_first:
                msgs.reverse()
            for conn, bag_t, data in msgs:
                writer.write(conn, bag_t, data)
    return frames


def bag_path(tmp_path, kind):
    return tmp_path / ("rec.bag" if kind == "ros1" else f"rec_{kind}")


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_frames_read_back_exactly_with_their_camera(tmp_path, kind):
    path = bag_path(tmp_path, kind)
    written = write_bag(path, kind)
    assert bagio.topics(path)[RGB_T] == bagio.IMAGE
    got = list(bagio.read_frames(path, RGB_T, DEPTH_T, INFO_T))
    assert [f.index for f in got] == [0, 1, 2]
    for i, (f, (rgb, depth)) in enumerate(zip(got, written)):
        np.testing.assert_array_equal(f.rgb, rgb)
        np.testing.assert_array_equal(f.depth, depth)  # frame 1 was big-endian
        assert f.depth.dtype == np.uint16 and f.depth_scale == 0.001
        assert f.stamp == T0 + i * SEC // 10 and f.depth_stamp == f.stamp + 5_000_000
        assert f.frame_id == "camera_color_optical_frame"
        assert f.camera == graspsel.Camera.from_matrix(K)
        assert f.note == ""


@pytest.mark.parametrize("kind", ["sqlite3", "mcap"])
def test_a_ros2_storage_file_reads_like_its_folder(tmp_path, kind):
    path = bag_path(tmp_path, kind)
    write_bag(path, kind)
    (db,) = path.glob("*.mcap" if kind == "mcap" else "*.db3")
    a = list(bagio.read_frames(path, RGB_T, DEPTH_T))
    b = list(bagio.read_frames(db, RGB_T, DEPTH_T))
    assert len(a) == len(b) == 3
    for fa, fb in zip(a, b):
        np.testing.assert_array_equal(fa.depth, fb.depth)
        assert fa.camera is None


def test_float_depth_bgr_images_and_depth_written_first(tmp_path):
    path = bag_path(tmp_path, "mcap")
    written = write_bag(path, "mcap", "32FC1", rgb_encoding="bgr8", depth_first=True)
    got = list(bagio.read_frames(path, RGB_T, DEPTH_T))
    for f, (rgb, depth) in zip(got, written):
        np.testing.assert_array_equal(f.rgb, rgb)
        np.testing.assert_array_equal(f.depth, depth)  # NaN holes compare equal
        assert f.depth.dtype == np.float32 and f.depth_scale is None


def test_pairing_takes_the_nearest_depth_within_the_tolerance(tmp_path):
    path = bag_path(tmp_path, "ros1")
    # Frame 0's depth is 12 ms late, frame 1's lost, frame 2's 30 ms early.
    write_bag(path, "ros1", lost_depth=(1,), offsets=[12_000_000, 0, -30_000_000])
    got = list(bagio.read_frames(path, RGB_T, DEPTH_T, max_dt=0.015))
    assert [f.depth is not None for f in got] == [True, False, False]
    assert got[1].note == "no depth image within 0.015 s" and got[1].rgb.shape == (H, W, 3)
    wide = list(bagio.read_frames(path, RGB_T, DEPTH_T, max_dt=0.05))
    # Frame 1 (lost) is 88 ms from frame 0's depth and 70 ms from frame 2's: still none.
    assert [None if f.depth is None else f.depth_stamp - f.stamp for f in wide] == [
        12_000_000, None, -30_000_000]


def test_bad_topics_and_paths_are_named(tmp_path):
    path = bag_path(tmp_path, "sqlite3")
    write_bag(path, "sqlite3")
    with pytest.raises(ValueError, match=r"^rgb_topic: /nope is not in the bag; it has .*/camera"):
        list(bagio.read_frames(path, "/nope", DEPTH_T))
    with pytest.raises(ValueError, match=r"^camera_info_topic: /camera/color/image_raw holds "
                       "sensor_msgs/msg/Image, not sensor_msgs/msg/CameraInfo"):
        list(bagio.read_frames(path, RGB_T, DEPTH_T, RGB_T))
    with pytest.raises(ValueError, match=r"^depth_topic: the same topic"):
        list(bagio.read_frames(path, RGB_T, RGB_T))
    with pytest.raises(FileNotFoundError, match=r"^bag: no such file"):
        list(bagio.read_frames(tmp_path / "missing.bag", RGB_T, DEPTH_T))
    junk = tmp_path / "junk.bag"
    junk.write_bytes(b"not a bag")
    with pytest.raises(ValueError, match=r"^bag: .*junk.bag cannot be read"):
        list(bagio.read_frames(junk, RGB_T, DEPTH_T))


def test_unsupported_encodings_are_refused():
    t = get_typestore(Stores.ROS2_HUMBLE).types
    msg = image_msg(t, T0, np.zeros((4, 4), np.uint8), "mono8")
    with pytest.raises(ValueError, match=r"^/rgb: image encoding 'mono8' is not an RGB"):
        bagio.decode_image(msg, "rgb", "/rgb")
    with pytest.raises(ValueError, match=r"^/d: depth encoding 'mono8' is not supported"):
        bagio.decode_image(msg, "depth", "/d")
    short = image_msg(t, T0, np.zeros((4, 4), np.uint16), "16UC1")
    short.step = 6
    with pytest.raises(ValueError, match=r"^/d: a 4x4 16UC1 image needs 8 bytes a row"):
        bagio.decode_image(short, "depth", "/d")


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_poses_written_and_read_back(tmp_path, kind):
    scene = collar_example((96, 128))
    grasps = graspsel.select(scene.mask, scene.depth, camera=scene.camera)
    assert len(grasps) == 2
    out = tmp_path / ("poses.bag" if kind == "ros1" else "poses")
    with bagio.PoseBagWriter(out, frame_id="base_link") as w:
        w.write(T0, grasps[0])
        w.write(T0, grasps[1])
        w.write(T0 + SEC, grasps[1])
    back = bagio.read_poses(out)
    assert [len(back["left"]), len(back["right"])] == [1, 2]
    stamp, frame, pos, quat = back["left"][0]
    assert stamp == T0 and frame == "base_link"
    np.testing.assert_allclose(pos, grasps[0].point_base)
    np.testing.assert_allclose(quat, grasps[0].quaternion)
    assert back["right"][1][0] == T0 + SEC
    with pytest.raises(ValueError, match=r"^out_bag: .* exists"):
        bagio.PoseBagWriter(out)
    no_pose = graspsel.select(scene.mask, scene.depth)[0]
    with bagio.PoseBagWriter(tmp_path / "p2.bag") as w, pytest.raises(ValueError, match="pose"):
        w.write(T0, no_pose)


class CollarSegmenter:
    """Every frame segments as the built-in collar, so the bag's frames get real grasps."""

    num_classes = 4

    def predict(self, rgb, depth, *, return_probs=False):
        mask = collar_example(rgb.shape[:2]).mask
        if return_probs:  # certain of every pixel, as the commands' probability gate reads it
            return mask, np.eye(4, dtype=np.float32)[mask].transpose(2, 0, 1)
        return mask


def test_cli_reads_a_bag_and_writes_json_lines_and_a_pose_bag(tmp_path, monkeypatch, capsys):
    from graspsel import cli
    from graspsel.commands import grasp as grasp_cmd

    path = bag_path(tmp_path, "mcap")
    write_bag(path, "mcap", lost_depth=(2,))
    # The frames' random depth (0.5-1.2 m, 10 % holes) gives the collar's grasps 3-D poses.
    monkeypatch.setattr(grasp_cmd, "_segmenter", lambda args: CollarSegmenter())
    out, poses = tmp_path / "g.jsonl", tmp_path / "poses.bag"
    rc = cli.main(["grasp", "--bag", str(path), "--rgb-topic", RGB_T, "--depth-topic", DEPTH_T,
                   "--camera-info-topic", INFO_T, "--out", str(out), "--out-bag", str(poses),
                   "--overlay-dir", str(tmp_path / "pics")])
    assert rc == 0, capsys.readouterr().err
    # A picture for each frame that had depth (frame 2 had none).
    assert sorted(p.name for p in (tmp_path / "pics").iterdir()) == [
        "frame_000000.png", "frame_000001.png"]
    lines = [json.loads(s) for s in out.read_text().splitlines()]
    assert [d["frame"] for d in lines] == [0, 1, 2]
    assert lines[2]["grasps"] == [] and lines[2]["skipped"].startswith("no depth image")
    for d in lines[:2]:
        assert d["dt"] == pytest.approx(0.005) and d["camera"]["fx"] == 80.0
        assert [g["side"] for g in d["grasps"]] == ["left", "right"]
        assert d["seconds"]["total"] >= 0
    back = bagio.read_poses(poses)
    assert [s for s, *_ in back["left"]] == [lines[0]["stamp"], lines[1]["stamp"]]
    np.testing.assert_allclose(back["right"][1][2], lines[1]["grasps"][1]["point_base"])
    assert "3 frame(s), 2 with two grasps" in capsys.readouterr().err
    # The values: each frame's grasps are the Pipeline's default selection on that frame
    # (mask, depth, camera): the field with the margin (docs/pipeline.md).
    from graspsel.pipeline import DEFAULT_FIELD, DEFAULT_MARGIN_CM

    frames = list(bagio.read_frames(path, RGB_T, DEPTH_T, INFO_T))
    for d, f in zip(lines[:2], frames):
        want = graspsel.select(collar_example(f.rgb.shape[:2]).mask, f.depth,
                               depth_scale=f.depth_scale, camera=f.camera, **DEFAULT_FIELD,
                               margin_cm=DEFAULT_MARGIN_CM)
        assert [tuple(g["pixel"]) for g in d["grasps"]] == [g.pixel for g in want]
        assert [g["depth"] for g in d["grasps"]] == pytest.approx([g.depth for g in want])


def test_cli_bag_errors_are_one_line_naming_the_flag(tmp_path, monkeypatch, capsys):
    from graspsel import cli
    from graspsel.commands import grasp as grasp_cmd

    path = bag_path(tmp_path, "sqlite3")
    write_bag(path, "sqlite3")
    monkeypatch.setattr(grasp_cmd, "_segmenter", lambda args: CollarSegmenter())
    base = ["grasp", "--bag", str(path), "--depth-topic", DEPTH_T]
    empty = tmp_path / "empty"
    empty.mkdir()
    garbage = tmp_path / "garbage.bag"
    garbage.write_bytes(b"#ROSBAG V2.0\n" + bytes(range(256)) * 8)
    cases = [
        ([*base, "--rgb-topic", "/x", "--camera-info-topic", INFO_T], "--rgb-topic: /x is not"),
        ([*base, "--rgb-topic", RGB_T], "--camera-info-topic: give it or --camera"),
        ([*base, "--rgb-topic", RGB_T, "--camera-info-topic", INFO_T, "--overlay", "o.png"],
         "--overlay: not with --bag"),
        ([*base, "--rgb-topic", RGB_T, "--camera-info-topic", INFO_T, "--max-dt", "-1"],
         "--max-dt: must be 0..3600 seconds"),
        # Issue 26, item 8: no OverflowError traceback.
        ([*base, "--rgb-topic", RGB_T, "--camera-info-topic", INFO_T, "--max-dt", "inf"],
         "--max-dt: must be 0..3600 seconds, got inf"),
        ([*base, "--rgb-topic", RGB_T, "--camera-info-topic", INFO_T, "--max-dt", "1e300"],
         "--max-dt: must be 0..3600 seconds"),
        # Item 6: 0 is not silently replaced by the REP 118 millimetres.
        ([*base, "--rgb-topic", RGB_T, "--camera-info-topic", INFO_T, "--depth-scale", "0"],
         "--depth-scale: must be positive"),
        # Item 11: an empty folder and a garbage file as --bag, named as such.
        (["grasp", "--bag", str(empty), "--depth-topic", DEPTH_T, "--rgb-topic", RGB_T,
          "--camera-info-topic", INFO_T], f"--bag: {empty} is an empty folder"),
        (["grasp", "--bag", str(garbage), "--depth-topic", DEPTH_T, "--rgb-topic", RGB_T,
          "--camera-info-topic", INFO_T], f"--bag: {garbage} cannot be read as a ROS bag"),
    ]
    for argv, message in cases:
        assert cli.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(f"graspsel grasp: error: {message}") and err.count("\n") == 1, err


def test_without_rosbags_the_command_names_the_extra(tmp_path, monkeypatch, capsys):
    import sys

    from graspsel import cli
    from graspsel.commands import grasp as grasp_cmd

    path = bag_path(tmp_path, "ros1")
    write_bag(path, "ros1")
    monkeypatch.setattr(grasp_cmd, "_segmenter", lambda args: CollarSegmenter())
    for name in [m for m in sys.modules if m == "rosbags" or m.startswith("rosbags.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "rosbags", None)  # import rosbags -> ImportError
    assert cli.main(["grasp", "--bag", str(path), "--rgb-topic", RGB_T, "--depth-topic",
                     DEPTH_T, "--camera-info-topic", INFO_T]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "pip install 'graspsel[ros]'" in err, err
