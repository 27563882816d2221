"""Real RGB-D sensors as scene presets: their colour modes with intrinsics ranges, the depth model
of each, and where a robot cell puts them (`SENSORS`, `resolve`, `sample_camera`)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from graspsel.synth import kinect, passive, stereo, tof

# Presets `mixed` draws from: the real sensors the shipped model trained on (`wide` is the legacy
# camera, kept for old figures; `zed2`, passive stereo, is held out of `mixed` on purpose: it is
# benchmarks/finetune_curve.py's unseen domain, and a dataset of it is asked for by name).
MIXED = ("kinect1", "d435", "azure")
# How far above the clip (base z) the collar can reach, and the margin kept inside the image
# (share of the half height) when the camera is aimed: the collar must be in view.
COLLAR_ABOVE_HOOK = 0.03
FRAME_MARGIN = 0.9


@dataclass(frozen=True)
class Mode:
    """One colour mode of a sensor (the frame depth is registered to).

    Attributes:
        size: image (height, width) in pixels.
        fx: range of the horizontal focal length, pixels.
        aspect: range of fy / fx.
        principal: largest offset (x, y) of the principal point from the image centre, pixels.
    """

    size: tuple[int, int]
    fx: tuple[float, float]
    aspect: tuple[float, float] = (0.998, 1.002)
    principal: tuple[float, float] = (5.0, 5.0)

    @property
    def nominal_fy(self) -> float:
        return 0.5 * (self.fx[0] + self.fx[1]) * 0.5 * (self.aspect[0] + self.aspect[1])


@dataclass(frozen=True)
class Sensor:
    """A sensor preset.

    Attributes:
        name: the name `generate_scene(sensor=)` and `graspsel synth --sensor` take.
        modes: its colour modes; empty for `wide`, which takes any size.
        depth_model: "kinect1" (structured light, `synth.kinect`), "stereo" (active stereo,
            `synth.stereo`), "tof" (time of flight, `synth.tof`) or "passive" (passive
            stereo, `synth.passive`).
        distance: range of the camera's distance to the point it is aimed at, metres (None
            for `wide`, which keeps the camera of generator version 2).
        description: one line for help texts.
    """

    name: str
    modes: tuple[Mode, ...]
    depth_model: str
    distance: tuple[float, float] | None
    description: str

    def mode(self, size: tuple[int, int] | None) -> Mode | None:
        """The mode of ``size`` (the first mode for None); None for `wide`.

        Raises:
            ValueError: the sensor has no mode of that size.
        """
        if not self.modes:
            return None
        if size is None:
            return self.modes[0]
        for m in self.modes:
            if tuple(m.size) == (int(size[0]), int(size[1])):
                return m
        raise ValueError(f"size: sensor {self.name!r} has no {size[0]}x{size[1]} mode; its "
                         f"modes (height x width) are {_modes_text(self)}")


def _modes_text(sensor: Sensor) -> str:
    return ", ".join(f"{m.size[0]}x{m.size[1]}" for m in sensor.modes)


# Figures and their sources: docs/synth.md, "Sensor presets".
SENSORS: dict[str, Sensor] = {
    "wide": Sensor("wide", (), "kinect1", None,
                   "generator version 2's camera: f = 0.72-0.80 x the smaller side, any size"),
    "kinect1": Sensor(
        "kinect1",
        (Mode((480, 640), fx=(518.9, 580.0), principal=(8.0, 15.0)),),
        "kinect1", (0.6, 1.4), "Kinect v1, colour 640x480 (W x H), structured light"),
    "d435": Sensor(
        "d435",
        (Mode((480, 640), fx=(605.0, 628.0), principal=(4.0, 4.0)),
         Mode((720, 1280), fx=(907.0, 942.0), principal=(6.0, 6.0))),
        "stereo", (0.6, 1.4), "RealSense D435, colour 640x480 or 1280x720 (W x H), active stereo"),
    "azure": Sensor(
        "azure",
        (Mode((720, 1280), fx=(605.0, 640.0), principal=(6.0, 6.0)),),
        "tof", (0.6, 1.4),
        "Azure Kinect DK, colour 1280x720 (W x H), NFOV unbinned time of flight"),
    "zed2": Sensor(
        "zed2",
        (Mode((720, 1280), fx=(520.0, 540.0), principal=(8.0, 8.0)),),
        "passive", (0.6, 1.4),
        "Stereolabs ZED 2, left camera 1280x720 (W x H), passive stereo (not in mixed)"),
}


def names() -> list[str]:
    """Every name `sensor=` takes: the presets and `mixed`."""
    return [*SENSORS, "mixed"]


def get(name: str) -> Sensor:
    """The preset called ``name``.

    Raises:
        ValueError: no such preset.
    """
    if name not in SENSORS:
        raise ValueError(f"sensor must be one of {', '.join(names())}, got {name!r}")
    return SENSORS[name]


def resolve(name: str, size: tuple[int, int] | None,
            rng: np.random.Generator) -> tuple[Sensor, tuple[int, int]]:
    """The preset and image size of a scene.

    Args:
        name: a preset, or "mixed" (a real preset drawn from ``rng``; with ``size`` only among
            the presets that have that mode, else one of its modes drawn too).
        size: (height, width), or None for the preset's first mode (750x750 for `wide`).
        rng: the scene's own stream for this choice (used by "mixed" only).

    Raises:
        ValueError: an unknown name, or a size the sensor(s) do not have.
    """
    if name == "mixed":
        pool = [SENSORS[n] for n in MIXED]
        if size is not None:
            want = (int(size[0]), int(size[1]))
            pool = [s for s in pool if any(tuple(m.size) == want for m in s.modes)]
            if not pool:
                have = "; ".join(f"{n}: {_modes_text(SENSORS[n])}" for n in MIXED)
                raise ValueError(f"size: no sensor of 'mixed' has a {want[0]}x{want[1]} mode "
                                 f"({have})")
        sensor = pool[int(rng.integers(len(pool)))]
        if size is None:
            size = sensor.modes[int(rng.integers(len(sensor.modes)))].size
        return sensor, (int(size[0]), int(size[1]))
    sensor = get(name)
    mode = sensor.mode(size)
    if mode is None:
        size = (750, 750) if size is None else size
        return sensor, (int(size[0]), int(size[1]))
    return sensor, tuple(mode.size)


def sample_intrinsics(sensor: Sensor, size: tuple[int, int],
                      rng: np.random.Generator) -> tuple[float, float, float, float]:
    """Draw (fx, fy, cx, cy) within the preset mode's ranges (`wide`: today's camera)."""
    h, w = size
    mode = sensor.mode(size)
    if mode is None:
        f = float(rng.uniform(0.72, 0.80)) * min(h, w)
        return (f, f, (w - 1) / 2.0, (h - 1) / 2.0)
    fx = float(rng.uniform(*mode.fx))
    fy = fx * float(rng.uniform(*mode.aspect))
    cx = (w - 1) / 2.0 + float(rng.uniform(-1.0, 1.0)) * mode.principal[0]
    cy = (h - 1) / 2.0 + float(rng.uniform(-1.0, 1.0)) * mode.principal[1]
    return (fx, fy, cx, cy)


def sample_depth_params(sensor: Sensor, size: tuple[int, int], rng: np.random.Generator) -> Any:
    """Draw the parameters of the preset's depth model."""
    if sensor.depth_model == "kinect1":
        return kinect.sample_kinect_params(rng)
    if sensor.depth_model == "stereo":
        return stereo.sample_stereo_params(rng)
    if sensor.depth_model == "tof":
        return tof.sample_tof_params(rng)
    if sensor.depth_model == "passive":
        return passive.sample_passive_params(rng)
    raise ValueError(f"depth_model: unknown {sensor.depth_model!r}")


def simulate_depth(model: str, depth_clean: np.ndarray, normals: np.ndarray,
                   albedo: np.ndarray, intrinsics: tuple[float, float, float, float],
                   params: Any, rng: np.random.Generator, image: np.ndarray | None = None,
                   ) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """Run a depth model: uint16 millimetres (0 = no depth) and the masks of why depth is lost.

    Args:
        model: the preset's ``depth_model``.
        depth_clean: (H, W) optical-axis depth, metres.
        normals: (H, W, 3) unit normals in the optical frame, facing the camera.
        albedo: (H, W) reflectance in [0, 1] (linear luminance of the surface colour).
        intrinsics: fx, fy, cx, cy.
        params: the model's parameters.
        rng: the noise stream.
        image: (H, W) linear luminance of the rendered image; the passive model matches on
            it (required there, ignored by the active models).
    """
    if model == "kinect1":
        return kinect.simulate(depth_clean, normals, intrinsics, params, rng)
    if model == "stereo":
        return stereo.simulate(depth_clean, normals, albedo, intrinsics, params, rng)
    if model == "tof":
        return tof.simulate(depth_clean, normals, albedo, intrinsics, params, rng)
    if model == "passive":
        if image is None:
            raise ValueError("image: the passive-stereo model needs the rendered luminance")
        return passive.simulate(depth_clean, image, intrinsics, params, rng)
    raise ValueError(f"model: unknown depth model {model!r}")


@dataclass(frozen=True)
class CameraDraw:
    """Where a preset's camera stands: position, roll/pitch/yaw (`scene.camera_pose`), the
    point it is aimed at and its distance to it (base frame, metres)."""

    position: tuple[float, float, float]
    rpy: tuple[float, float, float]
    target: tuple[float, float, float]
    distance: float


def sample_camera(sensor: Sensor, size: tuple[int, int], hook: tuple[float, float, float],
                  collar_drop: float, rng: np.random.Generator) -> CameraDraw:
    """Place a real preset's camera as a robot cell would: ``sensor.distance`` from a point on
    the collar, seen from up to 17° above and 9° to either side, aimed so that the collar
    (from ``COLLAR_ABOVE_HOOK`` above the clip to ``collar_drop`` below it) is in the frame.

    Every preset draws the same six numbers from ``rng``, so presets with the same distance
    range and frame height see a seed's garment from nearly the same place.

    Args:
        sensor: a preset with modes (not `wide`).
        size: its mode.
        hook: the clip's centre, base frame.
        collar_drop: how far below the clip the collar's lowest point can hang, metres.
        rng: the scene's camera stream.
    """
    mode = sensor.mode(size)
    if mode is None or sensor.distance is None:
        raise ValueError(f"sensor: {sensor.name!r} has no placement of its own")
    u = rng.random(5)
    d = sensor.distance[0] + u[0] * (sensor.distance[1] - sensor.distance[0])
    half = FRAME_MARGIN * d * (0.5 * size[0]) / mode.nominal_fy  # visible half height there
    # The aim's drop below the clip: the top of the collar under the frame's top, its bottom
    # above the frame's bottom; where both cannot hold the top wins (the collar's top and its
    # opening are what selection needs).
    lo = max(0.0, collar_drop - half)
    hi = max(lo, half - COLLAR_ABOVE_HOOK)
    drop = lo + u[1] * (hi - lo)
    target = np.array([hook[0], hook[1] + (u[2] - 0.5) * 0.06, hook[2] - drop])
    elevation = -0.05 + u[3] * 0.35  # radians; positive looks down
    azimuth = (u[4] - 0.5) * 0.3
    look = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                     -np.sin(elevation)])
    position = target - d * look
    roll = float(rng.uniform(-0.03, 0.03))
    return CameraDraw(position=tuple(float(v) for v in position),
                      rpy=(roll, float(elevation), float(azimuth)),
                      target=tuple(float(v) for v in target), distance=float(d))
