"""Seeded hanging-garment RGB-D scenes: a garment draped on a hanger, seen by a Kinect-like
camera, with exact per-pixel labels (`generate_scene`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from graspsel.synth import cloth, kinect, render
from graspsel.synth.garment import (
    BACK,
    COLLAR,
    Garment,
    GarmentParams,
    build_garment,
    sample_garment_params,
)

# Bumped whenever a change alters the output for a given seed; stored with every scene.
GENERATOR_VERSION = 2

# Optical frame axes in the base frame for a camera looking along base +x (SPEC §1): optical
# x = -base y, optical y = -base z, optical z = base x. Columns are the optical axes.
R_BASE_OPTICAL = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# Stiffness range of the interlined collar's bending constraints (cloth.interlining_pairs): a
# collar is several times stiffer than the body cloth (0.005-0.08 here) and keeps its fold.
COLLAR_BEND = (0.6, 0.9)

BAR_RADIUS = 0.006
# Gap between the rearmost clipped layer and the bar's surface: more than the half cloth
# thickness that capsule contacts keep free (cloth.step's margin), so nothing clipped starts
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
    """Everything drawn from the seed, JSON-ready through :meth:`to_dict`."""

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
    focal: float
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
    sensor: kinect.KinectParams
    drape_steps: int
    collar_bend: float | None = None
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
    """Garment colours: often white or scrub blue/green, as medical suits are, else anything."""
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


def sample_params(
    seed: int, size: tuple[int, int] = (750, 750), drape_steps: int = 90
) -> SceneParams:
    """Draw all parameters of a scene from ``seed``.

    Args:
        seed: non-negative integer.
        size: image (height, width); does not change anything else that is drawn.
        drape_steps: cloth-simulation steps of 1/60 s.
    """
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x67617270]))
    gp = sample_garment_params(rng)
    hook = (
        0.80 + rng.uniform(-0.05, 0.05),
        rng.uniform(-0.04, 0.04),
        1.30 + rng.uniform(-0.05, 0.05),
    )
    cam = (
        rng.uniform(-0.03, 0.03),
        hook[1] + rng.uniform(-0.03, 0.03),
        hook[2] - 0.36 + rng.uniform(-0.02, 0.02),
    )
    light = np.array([-1.0, rng.uniform(-0.8, 0.8), rng.uniform(0.2, 1.0)])
    cloth_c = _colour(rng)
    kind = ["plain", "plain", "stripes", "checks", "dots"][int(rng.integers(5))]
    collar_c = cloth_c if rng.random() < 0.7 else _colour(rng)
    # Drawn from a stream of its own so that everything else a seed gives stays as in version 1.
    collar_rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x636F6C6C]))
    collar_bend = float(collar_rng.uniform(*COLLAR_BEND))
    return SceneParams(
        seed=int(seed),
        size=(int(size[0]), int(size[1])),
        garment=gp,
        stretch=1.0,
        bend=float(rng.uniform(0.005, 0.08)),
        density=float(rng.uniform(0.12, 0.22)),
        hang_x=float(rng.uniform(-1.0, 1.0) * (gp.neck_width + 0.02)),
        hang_width=float(rng.uniform(0.06, 0.18)),
        tilt=float(rng.uniform(-0.25, 0.25)),
        yaw=float(rng.uniform(-0.35, 0.35)),
        hook=tuple(float(v) for v in hook),
        wall_x=float(hook[0] + rng.uniform(0.5, 1.8)),
        camera_position=tuple(float(v) for v in cam),
        camera_rpy=tuple(float(v) for v in rng.uniform(-0.03, 0.03, 3)),
        focal=float(rng.uniform(0.72, 0.80)),
        light_dir=tuple(float(v) for v in light / np.linalg.norm(light)),
        light=float(rng.uniform(0.55, 0.85)),
        ambient=float(rng.uniform(0.25, 0.45)),
        cloth_colour=cloth_c,
        print_colour=_colour(rng),
        collar_colour=collar_c,
        print_kind=kind,
        print_period=float(rng.uniform(0.01, 0.06)),
        print_angle=float(rng.uniform(0, np.pi)),
        wall_colour=tuple(float(v) for v in rng.uniform(0.4, 0.9, 3)),
        floor_colour=tuple(float(v) for v in rng.uniform(0.2, 0.6, 3)),
        image_noise=float(rng.uniform(1.0, 4.0)),
        sensor=kinect.sample_kinect_params(rng),
        drape_steps=int(drape_steps),
        collar_bend=collar_bend,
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
    for k in range(params.drape_steps):
        # Strong damping first: the placement is far from rest and should not swing for long.
        damping = 0.08 if k < params.drape_steps // 2 else 0.03
        x, v = cloth.step(
            model,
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


def _background(
    params: SceneParams,
    T: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Wall (x = wall_x) and floor (z = 0): depth, colour and optical-frame normal per pixel."""
    h, w = params.size
    fx, fy, cx, cy = intrinsics
    u = (np.arange(w) - cx) / fx
    v = (np.arange(h) - cy) / fy
    ray_cam = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((h, w))), axis=-1)
    R, t = T[:3, :3], T[:3, 3]
    ray = ray_cam @ R.T  # base-frame ray whose optical z component is 1: lambda = depth
    with np.errstate(divide="ignore", invalid="ignore"):
        lam_wall = np.where(ray[..., 0] > 1e-6, (params.wall_x - t[0]) / ray[..., 0], np.inf)
        lam_floor = np.where(ray[..., 2] < -1e-6, -t[2] / ray[..., 2], np.inf)
    wall = lam_wall <= lam_floor
    depth = np.minimum(lam_wall, lam_floor)
    pts = t + ray * depth[..., None]
    wall_c = np.asarray(params.wall_colour)
    floor_c = np.asarray(params.floor_colour)
    # Wall: plaster-like noise in world units so that it does not change with image size.
    n1 = render.value_noise((h, w), max(2.0, w / 40), rng)
    plaster = 0.9 + 0.1 * n1
    boards = 0.85 + 0.15 * np.abs(np.sin(pts[..., 1] * 12.0 + 3 * np.sin(pts[..., 0] * 2.0)))
    colour = np.where(wall[..., None], wall_c * plaster[..., None], floor_c * boards[..., None])
    # A skirting board where wall meets floor.
    skirting = wall & (pts[..., 2] < 0.08)
    colour[skirting] = 0.9
    normal_base = np.where(wall[..., None], np.array([-1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))
    normal_cam = normal_base @ R  # R^T n for row vectors
    return depth, colour, normal_cam


def render_state(
    params: SceneParams,
    state: GarmentState,
    T: np.ndarray,
    intrinsics: tuple[float, float, float, float],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Render RGB (float, linear), clean depth, labels and optical-frame normals."""
    rng = np.random.default_rng(np.random.SeedSequence([params.seed, 0x72656E64]))
    h, w = params.size
    g = state.garment
    R, t = T[:3, :3], T[:3, 3]
    # Hanger meshes (label 0) after the garment's triangles.
    hg = state.hanger
    pv, pt = render.capsule_mesh(hg.left, hg.right, hg.radius)
    post = np.array([0.01, 0.01, 0.0])
    sv, st = render.box_mesh(hg.post_bottom - post, hg.post_top + post)
    verts_base = np.concatenate([state.x, pv, sv])
    n_g, n_p = len(state.x), len(pv)
    tris = np.concatenate([g.triangles, pt + n_g, st + n_g + n_p])
    verts_cam = (verts_base - t) @ R
    raster = render.rasterize(verts_cam, tris, intrinsics, (h, w))
    bg_depth, bg_colour, bg_normal = _background(params, T, intrinsics, rng)
    fg = (raster.face >= 0) & (raster.depth < bg_depth)
    n_tri_g = len(g.triangles)
    is_garment = fg & (raster.face < n_tri_g)
    is_hanger = fg & ~is_garment
    depth = np.where(fg, raster.depth, bg_depth)
    label = np.zeros((h, w), dtype=np.uint8)
    label[is_garment] = g.tri_label[raster.face[is_garment]]

    # Normals: smooth on the cloth, flat on the hanger, turned towards the camera.
    vn = render.vertex_normals(verts_cam, tris)
    normal = render.interpolate(vn, tris, raster)
    normal /= np.maximum(np.linalg.norm(normal, axis=-1, keepdims=True), 1e-12)
    normal = np.where(fg[..., None], normal, bg_normal)
    fx, fy, cx, cy = intrinsics
    u = (np.arange(w) - cx) / fx
    v = (np.arange(h) - cy) / fy
    ray = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.ones((h, w))), axis=-1)
    facing = (normal * ray).sum(-1) > 0
    normal[facing] *= -1.0

    # Albedo: cloth colour and print in material coordinates; collar colour on the collar.
    pattern = render.interpolate(
        np.concatenate([g.pattern, np.zeros((len(verts_base) - n_g, 2))]), tris, raster
    )
    mask = render.fabric_print(
        pattern, params.print_kind, params.print_period, params.print_angle, 0.3
    )
    albedo = (
        np.asarray(params.cloth_colour) * (1 - mask[..., None])
        + np.asarray(params.print_colour) * mask[..., None]
    )
    face_g = np.where(is_garment, raster.face, 0)
    collar = is_garment & (g.tri_part[face_g] == COLLAR)
    albedo[collar] = params.collar_colour
    weave = 0.96 + 0.08 * render.value_noise((h, w), 1.5, rng)
    albedo = albedo * weave[..., None]
    albedo[is_hanger] = np.array([0.75, 0.75, 0.78])
    albedo = np.where(fg[..., None], albedo, bg_colour)

    light_cam = np.asarray(params.light_dir) @ R  # direction to the light, optical frame
    lambert = np.clip((normal * light_cam).sum(-1), 0.0, 1.0)
    # Cloth seen at grazing angles darkens a little (folds read as folds).
    view = np.clip(-(normal * ray / np.linalg.norm(ray, axis=-1, keepdims=True)).sum(-1), 0, 1)
    shade = params.ambient * (0.75 + 0.25 * view) + params.light * lambert
    rgb = albedo * shade[..., None]
    return rgb, depth, label, normal


def _to_uint8(rgb_linear: np.ndarray, noise: float, rng: np.random.Generator) -> np.ndarray:
    srgb = np.clip(rgb_linear, 0.0, 1.0) ** (1.0 / 2.2) * 255.0
    srgb = srgb + rng.standard_normal(srgb.shape) * noise
    return np.clip(np.round(srgb), 0, 255).astype(np.uint8)


def generate_scene(
    seed: int,
    *,
    size: tuple[int, int] = (750, 750),
    drape_steps: int = 90,
    params: SceneParams | None = None,
) -> Scene:
    """Generate one hanging-garment RGB-D scene.

    The same seed, size and steps give bit-identical arrays (for the same
    :data:`GENERATOR_VERSION` and numpy build).

    Args:
        seed: non-negative integer seed.
        size: image (height, width) in pixels.
        drape_steps: cloth-simulation steps of 1/60 s before the picture is taken.
        params: parameters to use instead of drawing them from the seed (``seed``, ``size``
            and ``drape_steps`` are then ignored).
    """
    if params is None:
        if not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        if len(size) != 2 or min(int(size[0]), int(size[1])) < 16:
            raise ValueError(f"size must be (height, width) of at least 16 pixels, got {size!r}")
        if drape_steps < 0:
            raise ValueError(f"drape_steps must be non-negative, got {drape_steps}")
        params = sample_params(int(seed), (int(size[0]), int(size[1])), int(drape_steps))
    h, w = params.size
    f = params.focal * min(h, w)
    intrinsics = (f, f, (w - 1) / 2.0, (h - 1) / 2.0)
    T = camera_pose(params.camera_position, params.camera_rpy)
    state = drape(params)
    rgb_lin, depth_clean, label, normal = render_state(params, state, T, intrinsics)
    noise_rng = np.random.default_rng(np.random.SeedSequence([params.seed, 0x6B696E65]))
    depth_mm, causes = kinect.simulate(depth_clean, normal, intrinsics, params.sensor, noise_rng)
    rgb = _to_uint8(rgb_lin, params.image_noise, noise_rng)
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
