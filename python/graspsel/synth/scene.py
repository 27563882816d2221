"""Seeded hanging-garment RGB-D scenes: a garment draped on a hanger, seen by a real sensor's
camera (`synth.sensors`), with exact per-pixel labels (`generate_scene`).

One room, over 500 lines: a scene's parameters, its independent random streams, the drape
and the assembly of the frame are read together whenever a seed's output changes (which
bumps ``GENERATOR_VERSION``); the rendering is `synth.render`, the garment `synth.garment`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from graspsel.synth import cloth, render, sensors
from graspsel.synth.garment import (
    BACK,
    COLLAR,
    Garment,
    GarmentParams,
    build_garment,
    sample_garment_params,
)

# Bumped whenever a change alters the output for a given seed; stored with every scene. 3: the
# drape on the compiled cloth kernel, the draws split into streams, sensor presets; version 2
# is the git tag synth-v2 (docs/synth.md, "Versions").
GENERATOR_VERSION = 3

# Optical frame axes in the base frame for a camera looking along base +x (SPEC §1): optical
# x = -base y, optical y = -base z, optical z = base x. Columns are the optical axes.
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# The scene's independent random streams (SeedSequence([seed, tag])), one per concern, so that
# the garment, its drape and the room a seed gives do not depend on the sensor that sees them.
STREAM_GARMENT = 0x67617270  # shape, cloth, hanging, colours and print
STREAM_ROOM = 0x726F6F6D  # wall, floor, lights
STREAM_CAMERA = 0x63616D65  # where the camera stands
STREAM_SENSOR = 0x73656E73  # intrinsics, image noise, depth-model parameters
STREAM_MIXED = 0x6D697864  # which preset (and mode) `mixed` picks

# Stiffness range of the interlined collar's bending constraints (cloth.interlining_pairs): a
# collar is several times stiffer than the body cloth (0.005-0.08 here) and keeps its fold.
COLLAR_BEND = (0.6, 0.9)

BAR_RADIUS = 0.006
# Gap between the rearmost clipped layer and the bar's surface: more than the half cloth
# thickness that capsule contacts keep free (the cloth step's margin), so nothing clipped starts
# inside the bar.
BAR_CLEARANCE = 0.007


@dataclass(frozen=True)
class Hanger:
    """A clip bar on a vertical post. The garment's back neck is clipped along the bar; a
    clipped vertex stays seated until it is lifted out of the clip (see ``sim``).

    Attributes:
        hook: (3,) centre of the clipped line (base frame).
        left: (3,) one end of the bar.
        right: (3,) the other end.
        post_top: (3,) top of the vertical post above the bar's centre.
        radius: bar radius, metres.
    """

    hook: np.ndarray
    left: np.ndarray
    right: np.ndarray
    post_top: np.ndarray
    radius: float = BAR_RADIUS

    @property
    def capsules(self) -> list[cloth.Capsule]:
        return [
            cloth.Capsule(self.left, self.right, self.radius),
            cloth.Capsule(self.post_bottom, self.post_top, 0.01),
        ]

    @property
    def post_bottom(self) -> np.ndarray:
        return 0.5 * (self.left + self.right) + np.array([0.0, 0.0, 0.02])


@dataclass
class SceneParams:
    """Everything drawn from the seed, JSON-ready through :meth:`to_dict`.

    ``sensor`` is the preset that saw the scene (the one drawn, for `mixed`), ``depth`` its
    depth model's parameters, ``camera_distance`` the camera's distance to the point it is
    aimed at (`wide`: to the clip's plane along base x) and ``camera_target`` that point
    (None for `wide`).
    """

    seed: int
    size: tuple[int, int]
    garment: GarmentParams
    stretch: float
    bend: float
    density: float
    hang_x: float
    hang_width: float
    tilt: float
    yaw: float
    hook: tuple[float, float, float]
    wall_x: float
    camera_position: tuple[float, float, float]
    camera_rpy: tuple[float, float, float]
    intrinsics: tuple[float, float, float, float]
    light_dir: tuple[float, float, float]
    light: float
    ambient: float
    cloth_colour: tuple[float, float, float]
    print_colour: tuple[float, float, float]
    collar_colour: tuple[float, float, float]
    print_kind: str
    print_period: float
    print_angle: float
    wall_colour: tuple[float, float, float]
    floor_colour: tuple[float, float, float]
    image_noise: float
    depth: Any
    drape_steps: int
    collar_bend: float | None = None
    sensor: str = "wide"
    depth_model: str = "kinect1"
    camera_distance: float = 0.0
    camera_target: tuple[float, float, float] | None = None
    version: int = GENERATOR_VERSION

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["size"] = list(self.size)
        return _jsonable(d)


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


@dataclass
class GarmentState:
    """The simulated garment as the trial needs it.

    Attributes:
        garment: the mesh and its labels.
        model: the cloth constraints.
        x: (N, 3) vertex positions, base frame.
        v: (N, 3) velocities.
        hang: vertex indices that hang on the peg.
        hanger: the hanger.
    """

    garment: Garment
    model: cloth.ClothModel
    x: np.ndarray
    v: np.ndarray
    hang: np.ndarray
    hanger: Hanger


@dataclass
class Scene:
    """One synthetic RGB-D frame of a hanging garment.

    Attributes:
        rgb: (H, W, 3) uint8.
        depth: (H, W) uint16 millimetres, 0 where the sensor gives no depth.
        depth_clean: (H, W) float32 metres, the exact optical-axis depth.
        label: (H, W) uint8 classes (0 background, 1 outer edge, 2 inner edge, 3 cloth).
        camera: the pinhole camera (a ``graspsel.Camera``).
        T_base_camera: (4, 4) camera pose in the robot base frame.
        params: everything drawn from the seed.
        state: the draped garment, hanger and cloth model.
        intrinsics: (fx, fy, cx, cy).
        missing_causes: boolean masks of why sensor pixels are missing.
    """

    rgb: np.ndarray
    depth: np.ndarray
    depth_clean: np.ndarray
    label: np.ndarray
    camera: Any
    T_base_camera: np.ndarray
    params: SceneParams
    state: GarmentState
    intrinsics: tuple[float, float, float, float]
    missing_causes: dict[str, np.ndarray] = field(default_factory=dict)


def _rotation(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation about base x (roll), y (pitch), z (yaw), applied in that order."""
    cr, sr, cp, sp, cy, sy = (
        np.cos(roll),
        np.sin(roll),
        np.cos(pitch),
        np.sin(pitch),
        np.cos(yaw),
        np.sin(yaw),
    )
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    return rz @ ry @ rx


def camera_pose(
    position: tuple[float, float, float], rpy: tuple[float, float, float]
) -> np.ndarray:
    """T_base_camera for a camera at ``position`` looking along base +x, turned by ``rpy``."""
    t = np.eye(4)
    t[:3, :3] = _rotation(*rpy) @ R_BASE_OPTICAL
    t[:3, 3] = position
    return t


def _colour(rng: np.random.Generator) -> tuple[float, float, float]:
    """Garment colours: often white or scrub blue/green, as medical suits are, sometimes
    near-black (black and navy scrubs; what active depth sensors lose), else anything."""
    r = rng.random()
    if r < 0.3:
        c = np.array([0.88, 0.88, 0.86]) * rng.uniform(0.9, 1.05) + rng.uniform(-0.03, 0.03, 3)
    elif r < 0.55:
        base = [
            np.array([0.45, 0.65, 0.80]),
            np.array([0.45, 0.72, 0.62]),
            np.array([0.3, 0.4, 0.6]),
        ]
        c = base[int(rng.integers(3))] * rng.uniform(0.8, 1.1) + rng.uniform(-0.05, 0.05, 3)
    elif r < 0.63:  # linear albedo a few percent: black, charcoal, navy
        c = rng.uniform(0.015, 0.05) + rng.uniform(0.0, 0.02, 3)
    else:
        c = rng.uniform(0.08, 0.9, 3)
    return tuple(float(v) for v in np.clip(c, 0.02, 0.98))


def hang_vertices(g: Garment, hang_x: float, hang_width: float) -> np.ndarray:
    """The vertices clipped to the hanger: the top of the back panel within ``hang_width`` of
    pattern x = ``hang_x``, and the collar folded down over it there.

    The paper changes the hanging point by hand for every frame and keeps the collar in view;
    clipping the back neck at a random place along it, over a random width, does both. A clip
    closes on every layer at the neck: the back panel and the collar lying on it (generator
    version 1 clipped the panel alone and left the collar between the panel and the bar, which
    pushed it through the panel).
    """
    p = g.pattern
    top = (g.vertex_part == BACK) | np.isin(
        np.arange(g.n_vertices), g.triangles[g.tri_part == BACK]
    )
    near = top & (g.vertex_part != COLLAR) & (p[:, 1] > -g.params.neck_back - 0.03)
    sel = near & (np.abs(p[:, 0] - hang_x) <= hang_width)
    if sel.sum() < 2:  # a narrow clip still holds the two nearest points
        d = np.where(near, np.abs(p[:, 0] - hang_x), np.inf)
        sel = np.zeros(len(p), dtype=bool)
        sel[np.argsort(d)[:2]] = True
    # The back half of the collar lies behind the back panel (rest z < 0) over the same strip,
    # within the same depth below the neck.
    lo, hi = p[sel, 0].min(), p[sel, 0].max()
    collar_back = (g.vertex_part == COLLAR) & (g.rest[:, 2] < 0)
    jaw = p[:, 1] > -g.params.neck_back - 0.03
    sel |= collar_back & jaw & (p[:, 0] >= lo - 0.01) & (p[:, 0] <= hi + 0.01)
    return np.nonzero(sel)[0]


def _stream(seed: int, tag: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), tag]))


def sample_params(
    seed: int,
    size: tuple[int, int] | None = None,
    drape_steps: int = 90,
    sensor: str = "wide",
) -> SceneParams:
    """Draw all parameters of a scene from ``seed``.

    The garment, its hanging and the room come from streams of their own, so the same seed
    gives the same draped garment in the same room whatever ``sensor`` and ``size`` are; the
    camera's place and the sensor's parameters come from two more streams.

    Args:
        seed: non-negative integer.
        size: image (height, width): one of the preset's modes (None: its first; `wide`: any
            size, None for 750x750; `mixed`: None draws a mode too).
        drape_steps: cloth-simulation steps of 1/60 s.
        sensor: a preset of ``synth.sensors.SENSORS`` or "mixed" (one drawn per seed).

    Raises:
        ValueError: an unknown sensor or a size it does not have.
    """
    preset, size = sensors.resolve(sensor, size, _stream(seed, STREAM_MIXED))
    rng = _stream(seed, STREAM_GARMENT)
    gp = sample_garment_params(rng)
    hook = (
        0.80 + rng.uniform(-0.05, 0.05),
        rng.uniform(-0.04, 0.04),
        1.30 + rng.uniform(-0.05, 0.05),
    )
    bend = float(rng.uniform(0.005, 0.08))
    density = float(rng.uniform(0.12, 0.22))
    hang_x = float(rng.uniform(-1.0, 1.0) * (gp.neck_width + 0.02))
    hang_width = float(rng.uniform(0.06, 0.18))
    tilt = float(rng.uniform(-0.25, 0.25))
    yaw = float(rng.uniform(-0.35, 0.35))
    cloth_c = _colour(rng)
    kind = ["plain", "plain", "stripes", "checks", "dots"][int(rng.integers(5))]
    collar_c = cloth_c if rng.random() < 0.7 else _colour(rng)
    print_c = _colour(rng)
    print_period = float(rng.uniform(0.01, 0.06))
    print_angle = float(rng.uniform(0, np.pi))
    # Drawn from a stream of its own so that everything else a seed gives stayed as in
    # version 1 when version 2 added it.
    collar_bend = float(_stream(seed, 0x636F6C6C).uniform(*COLLAR_BEND))

    room = _stream(seed, STREAM_ROOM)
    wall_x = float(hook[0] + room.uniform(0.5, 1.8))
    light = np.array([-1.0, room.uniform(-0.8, 0.8), room.uniform(0.2, 1.0)])
    light_power = float(room.uniform(0.55, 0.85))
    ambient = float(room.uniform(0.25, 0.45))
    wall_c = tuple(float(v) for v in room.uniform(0.4, 0.9, 3))
    floor_c = tuple(float(v) for v in room.uniform(0.2, 0.6, 3))

    cam = _stream(seed, STREAM_CAMERA)
    if preset.distance is None:  # `wide`: generator version 2's camera, about 0.8 m away
        position = (
            cam.uniform(-0.03, 0.03),
            hook[1] + cam.uniform(-0.03, 0.03),
            hook[2] - 0.36 + cam.uniform(-0.02, 0.02),
        )
        rpy = tuple(float(v) for v in cam.uniform(-0.03, 0.03, 3))
        distance, target = float(hook[0] - position[0]), None
    else:
        # The collar reaches below the clip by the neckline's depth and the collar's width,
        # more when the garment hangs tilted.
        drop = gp.neck_front + gp.collar_width + 0.03 + abs(tilt) * (gp.neck_width + 0.05)
        placed = sensors.sample_camera(preset, size, hook, drop, cam)
        position, rpy = placed.position, placed.rpy
        distance, target = placed.distance, placed.target

    sens = _stream(seed, STREAM_SENSOR)
    intrinsics = sensors.sample_intrinsics(preset, size, sens)
    image_noise = float(sens.uniform(1.0, 4.0))
    depth = sensors.sample_depth_params(preset, size, sens)
    return SceneParams(
        seed=int(seed),
        size=(int(size[0]), int(size[1])),
        garment=gp,
        stretch=1.0,
        bend=bend,
        density=density,
        hang_x=hang_x,
        hang_width=hang_width,
        tilt=tilt,
        yaw=yaw,
        hook=tuple(float(v) for v in hook),
        wall_x=wall_x,
        camera_position=tuple(float(v) for v in position),
        camera_rpy=tuple(float(v) for v in rpy),
        intrinsics=tuple(float(v) for v in intrinsics),
        light_dir=tuple(float(v) for v in light / np.linalg.norm(light)),
        light=light_power,
        ambient=ambient,
        cloth_colour=cloth_c,
        print_colour=print_c,
        collar_colour=collar_c,
        print_kind=kind,
        print_period=print_period,
        print_angle=print_angle,
        wall_colour=wall_c,
        floor_colour=floor_c,
        image_noise=image_noise,
        depth=depth,
        drape_steps=int(drape_steps),
        collar_bend=collar_bend,
        sensor=preset.name,
        depth_model=preset.depth_model,
        camera_distance=distance,
        camera_target=target,
    )


def make_hanger(clipped: np.ndarray, clearance: float = BAR_CLEARANCE) -> Hanger:
    """The clip bar just behind the clipped vertices (base-frame positions), spanning them.

    Args:
        clipped: (K, 3) positions of the clipped vertices.
        clearance: gap between the rearmost clipped layer and the bar's surface, metres.
    """
    c = clipped.mean(axis=0)
    # Bar axis: the clipped line's horizontal direction (base y after the garment's yaw).
    d = clipped[np.argmax(clipped[:, 1])] - clipped[np.argmin(clipped[:, 1])]
    d[2] = 0.0
    n = np.linalg.norm(d)
    d = d / n if n > 1e-6 else np.array([0.0, 1.0, 0.0])
    half = max(0.5 * n, 0.0) + 0.02
    # Behind the rearmost clipped layer (base +x is away from the robot), with clearance.
    behind = np.array([clipped[:, 0].max() - c[0] + BAR_RADIUS + clearance, 0.0, -0.005])
    centre = c + behind
    return Hanger(
        hook=c,
        left=centre - d * half,
        right=centre + d * half,
        post_top=centre + np.array([0.0, 0.0, 1.5]),
    )


def _place(
    params: SceneParams, g: Garment, clip: np.ndarray, rng: np.random.Generator
) -> np.ndarray:
    """Flat garment facing the robot, its clipped points at the hook, tilted in its plane and
    yawed, with small out-of-plane waves to seed folds."""
    # Garment frame -> base: pattern X to base -y (the viewer's right), Y up, layer Z to -x.
    x = np.stack([-g.rest[:, 2], -g.rest[:, 0], g.rest[:, 1]], axis=1)
    rel = x - x[clip].mean(axis=0)
    c, s = np.cos(params.tilt), np.sin(params.tilt)
    rel = rel @ np.array([[1, 0, 0], [0, c, -s], [0, s, c]]).T
    cy, sy = np.cos(params.yaw), np.sin(params.yaw)
    rel = rel @ np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]).T
    # Smooth waves along x, a few centimetres, vanishing at the clip.
    k = rng.uniform(4.0, 12.0, size=(3, 2))
    ph = rng.uniform(0, 2 * np.pi, size=3)
    amp = rng.uniform(0.005, 0.02, size=3)
    wave = sum(
        a * np.sin(rel[:, 1] * kk[0] + rel[:, 2] * kk[1] + p) for a, kk, p in zip(amp, k, ph)
    )
    r = np.linalg.norm(rel - rel[clip].mean(axis=0), axis=1)
    rel[:, 0] += wave * np.minimum(r / 0.1, 1.0)
    return np.asarray(params.hook) + rel


def drape(params: SceneParams, garment: Garment | None = None) -> GarmentState:
    """Clip the garment to the hanger and let it settle under gravity.

    Args:
        params: the scene parameters.
        garment: the mesh, if already built from ``params.garment``.
    """
    g = garment if garment is not None else build_garment(params.garment)
    model = cloth.build_model(
        g,
        stretch=params.stretch,
        bend=params.bend,
        density=params.density,
        collar_bend=params.collar_bend,
    )
    rng = np.random.default_rng(np.random.SeedSequence([params.seed, 0x64726170]))
    hang = hang_vertices(g, params.hang_x, params.hang_width)
    x = _place(params, g, hang, rng)
    hanger = make_hanger(x[hang])
    pinned_pos = x[hang].copy()
    tethers = cloth.make_tethers(model, hang)
    v = np.zeros_like(x)
    caps = hanger.capsules
    # The compiled step the trial uses (src/cloth.rs) with its plain contact model: averaged
    # contact pushes, no friction (version 2 draped with a NumPy solver of non-averaged pushes).
    kernel = cloth.Kernel.of(model)
    for k in range(params.drape_steps):
        # Strong damping first: the placement is far from rest and should not swing for long.
        damping = 0.08 if k < params.drape_steps // 2 else 0.03
        x, v = kernel.step(
            x,
            v,
            pinned=hang,
            pinned_pos=pinned_pos,
            capsules=caps,
            tethers=tethers,
            damping=damping,
        )
    return GarmentState(garment=g, model=model, x=x, v=v, hang=hang, hanger=hanger)


def _make_camera(intrinsics: tuple[float, float, float, float]) -> Any:
    import graspsel

    fx, fy, cx, cy = intrinsics
    return graspsel.Camera(fx=fx, fy=fy, cx=cx, cy=cy)


def generate_scene(
    seed: int,
    *,
    size: tuple[int, int] | None = None,
    drape_steps: int = 90,
    sensor: str = "wide",
    params: SceneParams | None = None,
    state: GarmentState | None = None,
) -> Scene:
    """Generate one hanging-garment RGB-D scene.

    The same seed, size, steps and sensor give bit-identical arrays (for the same
    :data:`GENERATOR_VERSION` and numpy build); the same seed and steps give the same draped
    garment in the same room whatever the sensor (`synth.sensors`).

    Args:
        seed: non-negative integer seed.
        size: image (height, width): for a real preset one of its modes (None: its first),
            for `wide` any size (None: 750x750, the paper's), for `mixed` None to draw a mode.
        drape_steps: cloth-simulation steps of 1/60 s before the picture is taken.
        sensor: "wide" (generator version 2's camera), "kinect1", "d435", "azure", or
            "mixed" (a real preset and mode drawn from the seed).
        params: parameters to use instead of drawing them from the seed (``seed``, ``size``,
            ``drape_steps`` and ``sensor`` are then ignored).
        state: the garment already draped from these parameters (another preset's scene of
            the same seed and steps), to skip the simulation.

    Raises:
        ValueError: a bad argument, named.
    """
    if params is None:
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if size is not None and (len(size) != 2 or min(int(size[0]), int(size[1])) < 16):
            raise ValueError(f"size must be (height, width) of at least 16 pixels, got {size!r}")
        if drape_steps < 0:
            raise ValueError(f"drape_steps must be non-negative, got {drape_steps}")
        if not isinstance(sensor, str):
            raise ValueError(f"sensor must be a preset name, got {sensor!r}")
        size = None if size is None else (int(size[0]), int(size[1]))
        params = sample_params(int(seed), size, int(drape_steps), sensor)
    if state is None:
        state = drape(params)
    return render_scene(params, state)


def render_scene(params: SceneParams, state: GarmentState) -> Scene:
    """Photograph a draped garment: render the view of ``params``' camera and run its sensor.

    Args:
        params: the scene parameters (camera, intrinsics, sensor).
        state: the draped garment (:func:`drape` of the same garment and steps).
    """
    intrinsics = tuple(float(v) for v in params.intrinsics)
    T = camera_pose(params.camera_position, params.camera_rpy)
    rgb_lin, depth_clean, label, normal, reflectance = render.render_state(
        params, state, T, intrinsics)
    noise_rng = np.random.default_rng(np.random.SeedSequence([params.seed, 0x6B696E65]))
    # Passive stereo matches on the image itself (albedo times shading), the others on the
    # surfaces' return; computed only where it is read.
    image = (rgb_lin @ np.array([0.2126, 0.7152, 0.0722]) if params.depth_model == "passive"
             else None)
    depth_mm, causes = sensors.simulate_depth(params.depth_model, depth_clean, normal,
                                              reflectance, intrinsics, params.depth, noise_rng,
                                              image=image)
    rgb = render.to_uint8(rgb_lin, params.image_noise, noise_rng)
    return Scene(
        rgb=rgb,
        depth=depth_mm,
        depth_clean=depth_clean.astype(np.float32),
        label=label,
        camera=_make_camera(intrinsics),
        T_base_camera=T,
        params=params,
        state=state,
        intrinsics=intrinsics,
        missing_causes=causes,
    )
