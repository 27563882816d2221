"""A simulated two-arm grasp-and-unfold trial on a synthetic scene, scored the way the paper's
robot experiment is: both grippers hold, the garment leaves the hanger, and it ends up unfolded."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graspsel.synth import cloth, render
from graspsel.synth.garment import COLLAR, FRONT

# Gripper geometry (a parallel-jaw gripper like Baxter's electric gripper), metres.
JAW_OPEN = 0.02  # half the opening between the fingers
FINGER_WIDTH = 0.024
FINGER_LENGTH = 0.04
# The gripper's fingertips go this far past the grasp point along the approach.
OVERSHOOT = 0.015
# Cloth area that must lie between the jaws for a pinch to hold (square metres).
MIN_PINCH_AREA = 2e-4
# Height a clipped vertex must rise above its seat to leave the clip.
CLIP_LIP = 0.015

# "Unfolded": the front panel, seen from the robot, covers at least half its flat area. 0.6 was
# chosen first; a pilot of 8 scenes showed that two collar points held as far apart as the
# cloth allows give 0.45-0.58, so no collar grasp could ever pass it. 0.5 is the round number
# below; docs/synth.md gives the success rates at 0.4, 0.5 and 0.6.
MIN_COVERAGE = 0.5


@dataclass
class TrialResult:
    """Outcome of one trial and the quantities it was judged on.

    Attributes:
        success: both held, off the hanger, and unfolded.
        held: per gripper, whether cloth was pinched and still held at the end.
        off_hanger: no vertex is left in the clip and no cloth rests on the bar.
        unfolded: front coverage at least MIN_COVERAGE, collar above the hem, front facing
            the robot.
        coverage: projected area of the front panel on the base y-z plane over its flat area.
        upright: mean height of the collar above the mean height of the front panel, metres.
        facing: area-weighted mean of the front panel normal's -x component (1 = flat,
            facing the robot; negative = back towards the robot).
        spread: final distance between the grippers, metres.
        collar_spread: spread over the straight flat-pattern distance between the grasped
            points (how far the cloth between them is opened).
        pinch_area: per gripper, cloth area between the jaws at closing (square metres).
        grasp_points: (2, 3) grasp points in the base frame.
        failure: a short reason when not successful.
    """

    success: bool
    held: tuple[bool, bool]
    off_hanger: bool
    unfolded: bool
    coverage: float
    upright: float
    facing: float
    spread: float
    collar_spread: float
    pinch_area: tuple[float, float]
    grasp_points: np.ndarray
    failure: str = ""
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "success": bool(self.success),
            "held": [bool(h) for h in self.held],
            "off_hanger": bool(self.off_hanger),
            "unfolded": bool(self.unfolded),
            "coverage": float(self.coverage),
            "upright": float(self.upright),
            "facing": float(self.facing),
            "spread": float(self.spread) if np.isfinite(self.spread) else None,
            "collar_spread": float(self.collar_spread),
            "pinch_area": [float(a) for a in self.pinch_area],
            "grasp_points": np.asarray(self.grasp_points, dtype=float).tolist(),
            "failure": self.failure,
        }


def grasp_pose(
    u: float,
    v: float,
    du: float,
    dv: float,
    depth_m: float,
    intrinsics: Sequence[float],
    T_base_camera: np.ndarray,
) -> np.ndarray:
    """The 4x4 grasp pose of SPEC §3 for a pixel, its outward image direction and its depth.

    Args:
        u: pixel column.
        v: pixel row.
        du: outward image direction, column component.
        dv: outward image direction, row component.
        depth_m: depth at the pixel, metres.
        intrinsics: fx, fy, cx, cy.
        T_base_camera: camera pose in the base frame.
    """
    fx, fy, cx, cy = intrinsics
    p_cam = np.array([(u - cx) * depth_m / fx, (v - cy) * depth_m / fy, depth_m, 1.0])
    p = (T_base_camera @ p_cam)[:3]
    g = T_base_camera[:3, :3] @ np.array([du, dv, 0.0])
    g[0] = 0.0
    n = np.linalg.norm(g)
    if n < 1e-9:
        raise ValueError("the grasp direction has no component in the base y-z plane")
    g /= n
    x_hat = np.array([1.0, 0.0, 0.0])
    d = np.sqrt(0.5) * x_hat + np.sqrt(0.5) * g
    xa = x_hat - (x_hat @ d) * d
    xa /= np.linalg.norm(xa)
    pose = np.eye(4)
    pose[:3, 0] = xa
    pose[:3, 1] = np.cross(d, xa)
    pose[:3, 2] = d
    pose[:3, 3] = p
    return pose


def _depth_at(depth: np.ndarray, u: int, v: int) -> float | None:
    """Mean of the valid 4-neighbour depths in metres (SPEC §2.5), None when there is none."""
    h, w = depth.shape
    vals = []
    for du, dv in ((1, 0), (-1, 0), (0, 1), (0, -1)):
        uu, vv = u + du, v + dv
        if 0 <= uu < w and 0 <= vv < h and depth[vv, uu] > 0:
            vals.append(float(depth[vv, uu]) / 1000.0)
    return float(np.mean(vals)) if vals else None


def _pose_of(grasp: Any, scene: Any) -> np.ndarray | None:
    """Grasp pose from a ``graspsel.Grasp`` (its own pose when it has one) or a tuple."""
    if hasattr(grasp, "pixel") and hasattr(grasp, "direction"):
        pose = getattr(grasp, "pose", None)
        if pose is not None:
            return np.asarray(pose, dtype=float)
        (u, v), (du, dv) = grasp.pixel, grasp.direction
    else:
        try:
            u, v, du, dv = (float(c) for c in grasp)
        except (TypeError, ValueError) as exc:
            raise ValueError(
                f"grasps must be graspsel.Grasp objects or (u, v, du, dv) tuples, got {grasp!r}"
            ) from exc
    h, w = scene.depth.shape
    if not (0 <= u < w and 0 <= v < h):
        raise ValueError(f"grasps: pixel ({u}, {v}) lies outside the {w}x{h} image")
    z = _depth_at(scene.depth, round(u), round(v))
    if z is None:
        return None  # the robot has no depth there: it cannot go
    return grasp_pose(u, v, du, dv, z, scene.intrinsics, scene.T_base_camera)


def _samples(x: np.ndarray, tri: np.ndarray, n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Points spread over every triangle (a barycentric lattice) and their triangle index."""
    bary = (
        np.array([(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)], dtype=float)
        / n
    )
    bary = (bary + 1.0 / (3 * n)) / (1.0 + 1.0 / n)  # pull the lattice off the edges
    pts = np.einsum("kb,tbd->tkd", bary, x[tri])
    return pts.reshape(-1, 3), np.repeat(np.arange(len(tri)), len(bary))


def pinch(x: np.ndarray, tri: np.ndarray, pose: np.ndarray) -> tuple[np.ndarray, float]:
    """Close the jaws at ``pose``: the vertices caught and the cloth area between the jaws.

    The fingers reach OVERSHOOT past the grasp point along the approach; whatever cloth lies in
    the box between the open jaws (JAW_OPEN either side of the mid-plane, FINGER_WIDTH wide,
    FINGER_LENGTH back from the tips) is caught. Cloth that is not within that reach along the
    approach direction is missed.
    """
    R, p = pose[:3, :3], pose[:3, 3]
    pts, t = _samples(x, tri)
    local = (pts - p) @ R
    inside = (
        (np.abs(local[:, 0]) <= JAW_OPEN)
        & (np.abs(local[:, 1]) <= FINGER_WIDTH / 2)
        & (local[:, 2] <= OVERSHOOT)
        & (local[:, 2] >= OVERSHOOT - FINGER_LENGTH)
    )
    if not inside.any():
        return np.zeros(0, dtype=np.int64), 0.0
    e1 = x[tri[:, 1]] - x[tri[:, 0]]
    e2 = x[tri[:, 2]] - x[tri[:, 0]]
    area = 0.5 * np.linalg.norm(np.cross(e1, e2), axis=1)
    per_sample = area / (len(pts) / len(tri))
    caught_area = float(per_sample[t[inside]].sum())
    verts = np.unique(tri[np.unique(t[inside])].ravel())
    # Only vertices near the jaws are held rigidly; the rest of a caught triangle hangs on.
    vl = (x[verts] - p) @ R
    near = (
        (np.abs(vl[:, 0]) <= JAW_OPEN + 0.01)
        & (np.abs(vl[:, 1]) <= FINGER_WIDTH / 2 + 0.015)
        & (vl[:, 2] <= OVERSHOOT + 0.015)
        & (vl[:, 2] >= OVERSHOOT - FINGER_LENGTH - 0.015)
    )
    return verts[near] if near.any() else verts, caught_area


def front_coverage(x: np.ndarray, garment: Any, resolution: float = 0.005) -> float:
    """Area of the front panel projected on the base y-z plane (as the robot sees it, folds
    counted once) over its flat area."""
    tri = garment.triangles[garment.tri_part == FRONT]
    used = np.unique(tri)
    y, z = x[:, 1], x[:, 2]
    y0, z1 = y[used].min() - resolution, z[used].max() + resolution
    cols = int(np.ceil((y[used].max() - y0) / resolution)) + 2
    rows = int(np.ceil((z1 - z[used].min()) / resolution)) + 2
    # Orthographic view through the perspective rasteriser: z = 1 everywhere, unit focal.
    verts = np.stack([(y - y0) / resolution, (z1 - z) / resolution, np.ones_like(y)], axis=1)
    r = render.rasterize(verts, tri, (1.0, 1.0, 0.0, 0.0), (rows, cols), near=0.5)
    return float((r.face >= 0).sum() * resolution**2 / garment.front_area)


def _facing(x: np.ndarray, garment: Any) -> float:
    tri = garment.triangles[garment.tri_part == FRONT]
    a, b, c = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
    n = np.cross(b - a, c - a)  # pattern winding: +Z of the front = towards the viewer
    area2 = np.linalg.norm(n, axis=1)
    return float(-n[:, 0].sum() / max(area2.sum(), 1e-12))


def trial(
    scene: Any,
    grasps: Sequence[Any],
    *,
    lift: float = 0.15,
    pull: float = 0.25,
    max_spread: float = 0.7,
    settle_steps: int = 10,
    move_steps: int = 30,
    final_steps: int = 30,
) -> TrialResult:
    """Grasp the scene's garment at two points, lift it off the hanger and spread it.

    Each gripper comes in along its grasp direction (SPEC §3, 45° to base +x) to the grasp
    point and closes; it holds what lies between its jaws (see :func:`pinch`). Both grippers
    then lift by ``lift``, draw back towards the robot by ``pull`` and move apart along base y
    until the cloth between them is taut (the straight distance reaches the shortest path
    along the cloth) or ``max_spread`` is reached, while the cloth simulation runs.

    Args:
        scene: a ``graspsel.synth.Scene``.
        grasps: two grasps, ``graspsel.Grasp`` objects or ``(u, v, du, dv)`` tuples (pixel and
            unit outward image direction); a tuple's 3-D point comes from the sensor depth.
        lift: lift height, metres.
        pull: distance drawn back towards the robot, metres.
        max_spread: largest distance between the grippers, metres.
        settle_steps: simulation steps after closing.
        move_steps: steps for the lift and for the draw-back.
        final_steps: steps to settle after spreading.
    """
    if len(grasps) != 2:
        raise ValueError(f"grasps must hold two grasps (one per arm), got {len(grasps)}")
    if lift < 0 or pull < 0 or max_spread <= 0:
        raise ValueError("lift and pull must be non-negative and max_spread positive")
    state = scene.state
    g = state.garment
    model = state.model
    x = state.x.copy()
    v = np.zeros_like(x)
    poses = [_pose_of(gr, scene) for gr in grasps]
    points = np.array([p[:3, 3] if p is not None else np.full(3, np.nan) for p in poses])
    caught, areas = [], []
    for pose in poses:
        if pose is None:
            caught.append(np.zeros(0, dtype=np.int64))
            areas.append(0.0)
            continue
        verts, area = pinch(x, g.triangles, pose)
        ok = area >= MIN_PINCH_AREA
        caught.append(verts if ok else np.zeros(0, dtype=np.int64))
        areas.append(area)
    # A vertex caught by both grippers belongs to the first.
    if len(caught[0]) and len(caught[1]):
        caught[1] = np.setdiff1d(caught[1], caught[0])
    held = tuple(len(c) > 0 for c in caught)

    seats = x[state.hang].copy()
    seated = np.ones(len(state.hang), dtype=bool)

    def clip(p: np.ndarray, w: np.ndarray) -> None:
        # A seated vertex is held sideways by the clip and from below by the bar; once lifted
        # out of the clip it is free for good.
        idx = state.hang[seated]
        s = seats[seated]
        p[idx, :2] = s[:, :2]
        p[idx, 2] = np.maximum(p[idx, 2], s[:, 2])
        rise = p[idx, 2] - s[:, 2]
        seated[np.nonzero(seated)[0][rise > CLIP_LIP]] = False

    pins = np.concatenate(caught) if any(held) else np.zeros(0, dtype=np.int64)
    owner = np.concatenate([np.full(len(c), k) for k, c in enumerate(caught)]).astype(int)
    start = x[pins].copy()
    tethers = cloth.make_tethers(model, pins) if len(pins) else None
    caps = state.hanger.capsules
    centres = np.array([x[c].mean(axis=0) if len(c) else points[k] for k, c in enumerate(caught)])

    def run(offsets: np.ndarray, steps: int) -> None:
        nonlocal x, v
        begin = current.copy()
        for k in range(steps):
            target = begin + (offsets - begin) * ((k + 1) / steps)
            x, v = cloth.step(
                model,
                x,
                v,
                pinned=pins,
                pinned_pos=start + target[owner],
                capsules=caps,
                projectors=(clip,),
                tethers=tethers,
            )
            current[:] = target

    current = np.zeros((2, 3))
    run(current.copy(), settle_steps)
    up = np.array([0.0, 0.0, lift])
    run(np.stack([up, up]), move_steps)
    back = up + np.array([-pull, 0.0, 0.0])
    run(np.stack([back, back]), move_steps)
    # Spread along base y, away from each other, until taut.
    collar_flat = 0.0
    path = np.inf
    if all(held):
        ca, cb = (g.pattern[c].mean(axis=0) for c in caught)
        collar_flat = float(np.linalg.norm(ca - cb))
        geo = cloth.make_tethers(model, caught[0], slack=1.0)
        to_b = np.isin(geo.vertex, caught[1])
        path = float(geo.length[to_b].min()) if to_b.any() else np.inf
    pos = centres + current
    side = np.sign(pos[1, 1] - pos[0, 1]) or 1.0
    sep = abs(pos[1, 1] - pos[0, 1])
    goal = min(max_spread, 0.97 * path) if np.isfinite(path) else max_spread
    if all(held):
        extra_half = max(goal - sep, 0.0) / 2
        n_spread = max(1, int(np.ceil(extra_half / 0.01)))
        spread_to = current.copy()
        spread_to[0, 1] -= side * extra_half
        spread_to[1, 1] += side * extra_half
        run(spread_to, n_spread)
    run(current.copy(), final_steps)

    final = np.array(
        [x[c].mean(axis=0) if len(c) else centres[k] + current[k] for k, c in enumerate(caught)]
    )
    spread = float(np.linalg.norm(final[0] - final[1]))
    # Off the hanger: nothing left in the clip, and no cloth lying on the bar.
    bar = state.hanger.capsules[0]
    ab = bar.b - bar.a
    tt = np.clip(((x - bar.a) @ ab) / (ab @ ab), 0, 1)
    dist = np.linalg.norm(x - (bar.a + tt[:, None] * ab), axis=1)
    on_bar = (dist < bar.radius + model.thickness) & (x[:, 2] > bar.a[2])
    off = (not seated.any()) and not on_bar.any()
    coverage = front_coverage(x, g)
    collar_z = x[g.vertex_part == COLLAR, 2].mean()
    front_z = x[np.unique(g.triangles[g.tri_part == FRONT]), 2].mean()
    upright = float(collar_z - front_z)
    facing = _facing(x, g)
    unfolded = coverage >= MIN_COVERAGE and upright > 0 and facing > 0
    success = all(held) and off and unfolded
    if not all(held):
        failure = "grasp missed"
    elif not off:
        failure = "still on the hanger"
    elif not unfolded:
        failure = "not unfolded"
    else:
        failure = ""
    return TrialResult(
        success=bool(success),
        held=(bool(held[0]), bool(held[1])),
        off_hanger=bool(off),
        unfolded=bool(unfolded),
        coverage=coverage,
        upright=upright,
        facing=facing,
        spread=spread,
        collar_spread=spread / collar_flat if collar_flat > 0 else 0.0,
        pinch_area=(float(areas[0]), float(areas[1])),
        grasp_points=points,
        failure=failure,
        extra={"final_positions": x},
    )
