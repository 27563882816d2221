"""Tests of the sensor presets (`synth.sensors`) and their depth models (`synth.stereo`,
`synth.tof`, `synth.passive`): intrinsics and hole statistics in their documented ranges, one
seed seen by two presets is one garment, drape and room, the camera frames the collar, and the
plumbing through `write_dataset` and `graspsel synth --sensor`."""

from __future__ import annotations

import json

import numpy as np
import pytest

from graspsel.synth import passive, sensors, stereo, tof
from graspsel.synth.scene import camera_pose, drape, generate_scene, render_scene, sample_params

REAL_MODES = [(s.name, m.size) for s in sensors.SENSORS.values() for m in s.modes]

# Documented ranges (docs/synth.md, "Sensor presets") of the share of pixels without depth, on
# the garment and over the frame, measured on seeds 0-15 with 90-step drapes and widened.
HOLES = {
    "kinect1": {"cloth": (0.03, 0.35), "frame": (0.03, 0.30)},
    "d435": {"cloth": (0.01, 0.20), "frame": (0.02, 0.25)},
    "azure": {"cloth": (0.0, 0.12), "frame": (0.003, 0.10)},
    # Passive stereo loses the plain walls and floor (no texture to match) and part of plain
    # cloth: seeds 0-15 gave 1.2-39 % on the garment, 55-88 % over the frame.
    "zed2": {"cloth": (0.0, 0.5), "frame": (0.4, 0.95)},
}


def _flat(h: int, w: int) -> np.ndarray:
    n = np.zeros((h, w, 3))
    n[..., 2] = -1.0
    return n


@pytest.mark.parametrize("name,size", REAL_MODES)
def test_intrinsics_fall_in_the_modes_ranges(name, size):
    mode = sensors.get(name).mode(size)
    for seed in range(40):
        p = sample_params(seed, size, 0, name)
        fx, fy, cx, cy = p.intrinsics
        assert p.size == size and p.sensor == name
        assert mode.fx[0] <= fx <= mode.fx[1]
        assert mode.aspect[0] <= fy / fx <= mode.aspect[1]
        assert abs(cx - (size[1] - 1) / 2) <= mode.principal[0]
        assert abs(cy - (size[0] - 1) / 2) <= mode.principal[1]
        assert sensors.get(name).distance[0] <= p.camera_distance <= sensors.get(name).distance[1]


def test_wide_keeps_the_old_camera_at_any_size():
    for seed, size in [(0, (750, 750)), (1, (480, 640)), (2, (96, 128))]:
        p = sample_params(seed, size, 0, "wide")
        fx, fy, cx, cy = p.intrinsics
        assert 0.72 <= fx / min(size) <= 0.80 and fx == fy
        assert (cx, cy) == ((size[1] - 1) / 2, (size[0] - 1) / 2)
        # About 0.8 m in front of the clip, looking along base +x.
        assert 0.7 < p.camera_distance < 0.9
    assert sample_params(3).size == (750, 750)


def test_a_size_the_sensor_lacks_is_an_error_naming_its_modes():
    with pytest.raises(ValueError, match=r"size: .*'d435'.*480x640, 720x1280"):
        sample_params(0, (750, 750), 0, "d435")
    with pytest.raises(ValueError, match=r"size: .*'azure'.*720x1280"):
        generate_scene(0, size=(480, 640), sensor="azure")
    with pytest.raises(ValueError, match=r"size: no sensor of 'mixed'"):
        sample_params(0, (100, 100), 0, "mixed")
    with pytest.raises(ValueError, match=r"sensor must be one of wide, kinect1, d435, azure, zed2, "
                                         r"mixed"):
        generate_scene(0, sensor="kinect2")
    # The first mode is the default.
    assert sample_params(0, None, 0, "d435").size == (480, 640)
    assert sample_params(0, None, 0, "azure").size == (720, 1280)


def test_mixed_is_the_preset_and_mode_it_draws():
    seen = set()
    for seed in range(30):
        p = sample_params(seed, None, 5, "mixed")
        assert p.sensor in sensors.MIXED
        seen.add((p.sensor, p.size))
        assert p.to_dict() == sample_params(seed, p.size, 5, p.sensor).to_dict()
    assert seen == {(n, tuple(s)) for n, s in REAL_MODES if n in sensors.MIXED}
    # With a size, only the presets that have that mode.
    drawn = {sample_params(seed, (480, 640), 0, "mixed").sensor for seed in range(30)}
    assert drawn == {"kinect1", "d435"}


def test_one_seed_two_presets_same_garment_drape_and_room():
    a = generate_scene(7, sensor="kinect1", drape_steps=4)
    b = generate_scene(7, sensor="d435", drape_steps=4)
    np.testing.assert_array_equal(a.state.x, b.state.x)
    np.testing.assert_array_equal(a.state.garment.triangles, b.state.garment.triangles)
    pa, pb = a.params.to_dict(), b.params.to_dict()
    scene_keys = ["garment", "bend", "density", "hang_x", "hang_width", "tilt", "yaw", "hook",
                  "collar_bend", "cloth_colour", "print_colour", "collar_colour", "print_kind",
                  "print_period", "print_angle", "wall_x", "wall_colour", "floor_colour",
                  "light_dir", "light", "ambient"]
    assert {k: pa[k] for k in scene_keys} == {k: pb[k] for k in scene_keys}
    # What the sensor decides differs.
    assert a.params.depth_model == "kinect1" and b.params.depth_model == "stereo"
    assert a.intrinsics != b.intrinsics
    # `wide` too: the same garment as in version 2's camera.
    c = generate_scene(7, size=(64, 64), drape_steps=4)
    np.testing.assert_array_equal(a.state.x, c.state.x)


def test_camera_frames_the_collar_for_every_preset():
    """The collar's outer- and inner-edge vertices project into the frame, in front of the
    camera, for most seeds and every real mode (the garment is draped once per seed)."""
    for seed in range(3):
        state = drape(sample_params(seed, None, 10, "kinect1"))
        g = state.garment
        for name, size in REAL_MODES:
            p = sample_params(seed, size, 10, name)
            T = camera_pose(p.camera_position, p.camera_rpy)
            fx, fy, cx, cy = p.intrinsics
            for label in (1, 2):
                q = (state.x[np.unique(g.triangles[g.tri_label == label])] - T[:3, 3]) @ T[:3, :3]
                u = fx * q[:, 0] / q[:, 2] + cx
                v = fy * q[:, 1] / q[:, 2] + cy
                inside = (q[:, 2] > 0.3) & (u >= 0) & (u < size[1]) & (v >= 0) & (v < size[0])
                assert inside.mean() > 0.9, (seed, name, size, label, inside.mean())


@pytest.fixture(scope="module")
def preset_scenes():
    """One seed's garment photographed by every real mode (one drape)."""
    state = drape(sample_params(4, None, 12, "kinect1"))
    return {(n, s): render_scene(sample_params(4, s, 12, n), state) for n, s in REAL_MODES}


def test_rendered_frames_hold_the_collar_and_holes_in_range(preset_scenes):
    for (name, size), s in preset_scenes.items():
        assert s.label.shape == size and s.depth.shape == size and s.rgb.shape == (*size, 3)
        assert (s.label == 1).sum() > 200 and (s.label == 2).sum() > 200, name
        missing = s.depth == 0
        lo, hi = HOLES[name]["cloth"]
        assert lo <= missing[s.label > 0].mean() <= hi, (name, size, missing[s.label > 0].mean())
        lo, hi = HOLES[name]["frame"]
        assert lo <= missing.mean() <= hi, (name, size, missing.mean())
        # Where depth is given it is the surface's, to the sensor's noise.
        ok = (s.depth > 0) & (s.label > 0)
        err = np.abs(s.depth[ok] / 1000.0 - s.depth_clean[ok])
        assert np.median(err) < 0.01, name


def test_stereo_noise_grows_with_z_squared_as_the_white_paper_says():
    p = stereo.StereoParams(edge_loss=0.0, dark_level=1e-6, dropout=0.0)
    h, w = 120, 160
    intr = (600.0, 600.0, 79.5, 59.5)
    got = []
    for z in (0.6, 1.2):
        mm, _ = stereo.simulate(np.full((h, w), z), _flat(h, w), np.full((h, w), 0.5), intr, p,
                                np.random.default_rng(0))
        d = mm[mm > 0] / 1000.0
        assert (mm > 0).mean() > 0.95
        got.append(d.std())
        assert abs(d.mean() - z) < 0.2 * float(stereo.rms_error(z, p)) + 0.001
        assert 0.75 < d.std() / float(stereo.rms_error(z, p)) < 1.25
    assert 3.0 < got[1] / got[0] < 5.0


def test_stereo_invalid_band_is_focal_times_baseline_over_z_on_the_left():
    """In the left imager's own frame (no offset, the same FOV) the band is f B / z columns."""
    h, w, f = 8, 400, 300.0
    hfov = float(np.rad2deg(2 * np.arctan((w / 2) / f)))
    p = stereo.StereoParams(depth_hfov=hfov, left_offset=0.0)
    for z in (0.6, 1.0):
        band = stereo.invalid_band(np.full((h, w), z), (f, f, (w - 1) / 2, (h - 1) / 2), p)
        cols = np.nonzero(band[0])[0]
        assert cols.min() == 0 and abs(len(cols) - f * p.baseline / z) <= 1.0
    # The D435's own geometry: the band lies outside a colour frame at robot-cell distances.
    d435 = stereo.StereoParams()
    assert not stereo.invalid_band(np.full((4, 640), 0.6), (615.0, 615.0, 319.5, 1.5), d435).any()


def test_stereo_loses_the_wall_left_of_a_near_board_and_dark_cloth():
    h, w, f = 10, 300, 500.0
    depth = np.full((h, w), 2.0)
    depth[:, 150:] = 0.8
    albedo = np.full((h, w), 0.5)
    albedo[:, 250:] = 0.005  # a dark patch on the board
    p = stereo.StereoParams(edge_loss=0.0, dropout=0.0, left_offset=0.0)
    mm, causes = stereo.simulate(depth, _flat(h, w), albedo, (f, f, 149.5, 4.5), p,
                                 np.random.default_rng(0))
    hidden = np.nonzero(causes["occlusion"][0])[0]
    width = f * p.baseline * (1 / 0.8 - 1 / 2.0)  # the wall strip the right imager cannot see
    assert hidden.max() == 149 and abs(len(hidden) - width) <= 1.5
    assert (mm[:, 250:] == 0).mean() > 0.9 and (mm[:, 160:240] == 0).mean() < 0.05


def _passive_frame(depth: np.ndarray, lum: np.ndarray, p: passive.PassiveParams,
                   f: float = 500.0, seed: int = 0):
    h, w = depth.shape
    return passive.simulate(depth, lum, (f, f, (w - 1) / 2, (h - 1) / 2), p,
                            np.random.default_rng(seed))


def _textured(h: int, w: int, seed: int = 1) -> np.ndarray:
    return np.random.default_rng(seed).uniform(0.1, 0.5, (h, w))


def test_passive_noise_grows_with_z_squared_and_the_band_is_fb_over_z():
    p = passive.PassiveParams(bleed=0.0)
    h, w, f = 120, 400, 500.0
    got = []
    for z in (0.6, 1.2):
        mm, causes = _passive_frame(np.full((h, w), z), _textured(h, w), p, f)
        band = np.nonzero(causes["band"][0])[0]
        assert band.min() == 0 and abs(len(band) - f * p.baseline / z) <= 1.0
        d = mm[:, int(f * p.baseline / z) + 2:]
        d = d[d > 0] / 1000.0
        got.append(d.std())
        assert 0.75 < d.std() / float(passive.rms_error(z, f, p)) < 1.25
        assert abs(d.mean() - z) < 0.2 * float(passive.rms_error(z, f, p)) + 0.001
    assert 3.0 < got[1] / got[0] < 5.0


def test_passive_loses_flat_and_dark_image_regions_not_textured_ones():
    """The holes follow the image: no texture or no light, no match."""
    h, w = 60, 400
    lum = _textured(h, w)
    lum[:, 200:300] = 0.3  # a plain, lit surface
    lum[:, 300:] = _textured(h, 100, 2) * 0.01  # textured but in the dark
    p = passive.PassiveParams(bleed=0.0)
    mm, causes = _passive_frame(np.full((h, w), 1.0), lum, p)
    assert (mm[:, 80:190] > 0).mean() > 0.97
    assert (mm[:, 210:290] == 0).mean() > 0.97 and causes["texture"][:, 210:290].mean() > 0.97
    assert (mm[:, 310:] == 0).mean() > 0.9 and causes["dark"][:, 310:].mean() > 0.5


def test_passive_bleeds_the_near_depth_over_the_far_side_of_an_edge_only():
    h, w = 20, 300
    depth = np.full((h, w), 2.0)
    depth[:, :150] = 0.8  # a near board on the left: no occlusion to its right for this rig
    p = passive.PassiveParams(bleed=1.0, window=4, subpixel=0.01)
    mm, causes = _passive_frame(depth, _textured(h, w), p)
    cols = np.nonzero(causes["bleed"].any(axis=0))[0]
    assert cols.min() >= 150 and cols.max() <= 150 + p.window  # the far side, one window wide
    assert np.all(np.abs(mm[:, 150:150 + p.window][mm[:, 150:150 + p.window] > 0] - 800) < 10)
    assert not causes["bleed"][:, :150].any()


def test_zed2_is_held_out_of_mixed_and_needs_the_image():
    assert "zed2" in sensors.SENSORS and "zed2" not in sensors.MIXED
    assert sensors.get("zed2").depth_model == "passive"
    with pytest.raises(ValueError, match=r"^image"):
        sensors.simulate_depth("passive", np.ones((4, 4)), _flat(4, 4), np.ones((4, 4)),
                               (5.0, 5.0, 1.5, 1.5), passive.PassiveParams(),
                               np.random.default_rng(0))


def test_tof_errors_stay_within_the_specification():
    h, w = 100, 100
    intr = (600.0, 600.0, 49.5, 49.5)
    for z in (0.6, 1.4):
        for offset in (-1.0, 1.0):
            p = tof.ToFParams(offset=offset, low_signal=1e-6, multipath=0.0, sigma_1m=0.003)
            mm, _ = tof.simulate(np.full((h, w), z), _flat(h, w), np.full((h, w), 0.3), intr,
                                 p, np.random.default_rng(1))
            d = mm[mm > 0] / 1000.0
            assert d.std() <= tof.RANDOM_STD_MAX
            assert 0.8 < d.std() / float(tof.random_std(z, 0.3, p)) < 1.2
            assert abs(d.mean() - z) <= float(tof.systematic_bound(z)) + 0.001
            assert np.sign(d.mean() - z) == np.sign(offset)


def test_tof_flying_pixels_lie_between_the_two_surfaces_and_multipath_reads_farther():
    h, w = 40, 200
    depth = np.full((h, w), 2.0)
    depth[:, 100:] = 1.0
    p = tof.ToFParams(sigma_1m=1e-5, low_signal=1e-6, flying=1.0, edge_invalid=0.0,
                      multipath=0.05, depth_offset=0.0)
    mm, causes = tof.simulate(depth, _flat(h, w), np.full((h, w), 0.5), (600.0, 600.0, 99.5,
                              19.5), p, np.random.default_rng(2))
    fly = causes["flying"]
    assert fly.any() and not fly[:, :90].any() and not fly[:, 110:].any()
    d = mm[fly] / 1000.0
    assert ((d > 1.0) & (d < 2.0)).mean() > 0.9
    # The wall beside the board lies behind its surroundings: it reads farther; the board and
    # the wall far from it do not.
    near_wall = mm[:, 94:99] / 1000.0 - 2.0
    assert near_wall.mean() > 0.002
    assert abs(mm[:, 120:].mean() / 1000.0 - 1.0) < 0.001
    assert abs(mm[:, :20].mean() / 1000.0 - 2.0) < 0.001


def test_write_dataset_and_synth_command_record_the_sensor(tmp_path):
    from graspsel.cli import main
    from graspsel.synth.dataset import load_scene, scene_seed, write_dataset

    out = tmp_path / "mixed"
    # `mixed` at 480x640 draws kinect1 or d435 per scene (the 720p modes cost more to render).
    write_dataset(out, 2, 3, sensor="mixed", size=(480, 640), drape_steps=2, progress=False)
    drawn = set()
    for i in range(2):
        meta = json.loads((out / "meta" / f"00000{i}.json").read_text())
        want = sample_params(scene_seed(3, i), (480, 640), 2, "mixed")
        assert meta["sensor"] == want.sensor == meta["params"]["sensor"]
        assert meta["sensor_option"] == "mixed" and meta["params"]["size"] == [480, 640]
        assert [meta["camera"][k] for k in ("fx", "fy", "cx", "cy")] == list(want.intrinsics)
        assert meta["params"]["camera_distance"] == want.camera_distance
        drawn.add(want.sensor)
    assert drawn == {"kinect1", "d435"}
    scene = load_scene(out, "000001")
    assert scene.params.sensor == meta["sensor"]
    with pytest.raises(ValueError, match="--sensor"):
        write_dataset(out, 2, 3, sensor="kinect1", drape_steps=2, progress=False)

    cli = tmp_path / "cli"
    assert main(["synth", "--out", str(cli), "--count", "1", "--sensor", "kinect1",
                 "--drape-steps", "2", "--no-progress"]) == 0
    meta = json.loads((cli / "meta" / "000000.json").read_text())
    assert meta["sensor"] == "kinect1" and meta["camera"]["width"] == 640
    assert main(["synth", "--out", str(tmp_path / "bad"), "--count", "1", "--sensor", "azure",
                 "--size", "480", "640", "--no-progress"]) == 2
