"""A simulated two-arm grasp-and-unfold trial on a synthetic scene, scored the way the paper's
robot experiment is: both grippers grasp the garment, take it off the hanger and perform the
unfold, and the garment is judged at rest (see docs/synth.md, "The trial")."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graspsel.synth import cloth, render
from graspsel.synth.garment import COLLAR, FRONT

# Gripper geometry (a parallel-jaw gripper like Baxter's electric gripper), metres. The jaws
# close along the pose's x axis (the part of base x orthogonal to the approach), so one finger
# passes in front of the cloth and one behind it.
JAW_OPEN = 0.02  # half the opening between the finger pads
FINGER_WIDTH = 0.024
FINGER_LENGTH = 0.04
PAD_AREA = FINGER_WIDTH * FINGER_LENGTH
# The gripper's fingertips go this far past the grasp point along the approach.
OVERSHOOT = 0.015
# A layer that turns through more than this between two adjacent triangles inside the jaws is a
# fold a finger can get behind: past 90° the cloth presents its back to the approaching finger.
FOLD_ANGLE = np.pi / 2
# A layer covering less than a third of a finger pad between the jaws is a sliver at their
# corner: the pads brush past it.
MIN_LAYER_AREA = PAD_AREA / 3
# Cloth thickness (the cloth model's self-collision distance): a layer more than this in
# front of the one aimed at lies in the fingers' way.
CLOTH_THICKNESS = 0.01
# The jaws take at most this many layers: a finger that got behind the first layer's edge or
# fold passes a second only if that one also ends or folds between the jaws.
MAX_LAYERS = 2
# Grip force of the closed jaws (N) and the friction coefficient of cloth on the finger pads:
# an electric parallel gripper of Baxter's kind squeezes with some tens of newtons (we take 20 N)
# and rubber pads on cotton have mu ~ 0.5. A bite of cloth holds 2 mu F (two pad faces) times
# the share of the pad it covers; more load than that and it slips out.
GRIP_FORCE = 20.0
PAD_FRICTION = 0.5
# The force at which the robot stops spreading (its "taut"): the cloth between the grippers
# pulls with about this much once it is straight (N).
TAUT_FORCE = 2.0
# Taut: the straight distance between the jaw centres reaches this share of the shortest path
# along the collar and the front panel between the two bites.
TAUT_RATIO = 0.97
# Height a clipped vertex must rise above its seat to leave the clip, and how far the cloth may
# be dragged out of the clip's jaws before the clip lets it go (its jaw depth).
CLIP_LIP = 0.015
CLIP_PULL = 0.02
# Speeds are measured as displacement over a window of this many steps (1/6 s: five frames of
# a 30 Hz camera), so that the solver's back-and-forth jitter of touching vertices does not
# count as motion of the garment.
SPEED_WINDOW = 10
# At rest: the garment's root-mean-square displacement over SPEED_WINDOW is below what the
# scene camera can resolve there: one pixel at the ~0.8 m viewing distance (f = 0.72-0.80 x
# 480 px at 480x640: 2.1-2.3 mm), above the Kinect's axial noise there (sigma ~1.3 mm). 2 mm
# in 1/6 s is 1.2 cm/s (kinetic energy 7e-5 J/kg). Session 2 used 2 cm/s (3.3 mm, taken from
# nothing measured).
REST_DISPLACEMENT = 0.002
REST_SPEED = REST_DISPLACEMENT / (SPEED_WINDOW / 60.0)
# The most steps spent waiting for rest (each 1/60 s): the robot holds still at most 3 s
# before it scores what it sees.
MAX_SETTLE_STEPS = 180
# Damping per step while the arms hold still at the end (air drag on a hanging garment): the
# rest state is scored, not the swing.
SETTLE_DAMPING = 0.1
# Contact between cloth layers in the trial (the options of cloth.Kernel.step). Coulomb
# friction, static and kinetic, of woven cotton on cotton (measured fabric-on-fabric
# coefficients lie around 0.3-0.6): layers resting on each other stick instead of creeping.
# The overlap a substep starts with is removed without turning into velocity
# (pre-stabilisation). How a contact's push reaches the vertices: CONSERVE_MOMENTUM below
# (sessions 3-4 averaged the pushes per vertex: a vertex stands for itself and up to ~6
# triangle centroids, and summing their pushes overshot by that factor). Session 2 had none
# of these, and a velocity damping of touching vertices instead (0.1 per substep, now none):
# its garments crept at 2-5 cm/s for seconds after the arms stopped, driven by the contact pushes
# (with self-collision off, the same garments came to rest within about 1 s).
CLOTH_FRICTION: tuple[float, float] | None = (0.5, 0.4)
PRESTABILIZE = True
# Search cloth-cloth contacts in every substep (on the positions it predicts), not once per
# step (see docs/synth.md, "Scoring at rest").
DETECT_EVERY_SUBSTEP = False
# (Only for the averaged pushes; the momentum-conserving pass weighs by inverse mass anyway.)
MASS_WEIGHTED_CONTACTS = False
# Each cloth-cloth contact is projected as a constraint on the vertices it involves (a
# centroid's share spread over its three vertices by barycentric weight and inverse mass) and
# relaxed per contact, so that the contact pass conserves momentum (cloth.Kernel.step's
# conserve_momentum). Sessions 3-4 averaged the pushes per point and per vertex and moved a
# centroid's push onto each of its vertices whole: the pass then shifted the free cloth's
# centre of mass by 2-5 um per substep (gravity: 1.1 um), in directions that changed as contacts
# came and went, and garments held still rose by up to 2 mm and kept moving for 4-6 s. See
# docs/synth.md, "The trial in session 5".
CONSERVE_MOMENTUM = True
# The arms move along minimum-jerk profiles (zero velocity and acceleration at both ends of
# each motion), as a robot's trajectory generator does; session 2 started and stopped them at
# full speed, which set the hanging garment swinging.
SMOOTH_MOTION = True
# Steps (1/60 s) for the lift and for the draw-back: 0.67 s each, so that the 25 cm draw-back
# runs at 0.375 m/s on average and 0.7 m/s at its peak, inside a Baxter arm's ~1 m/s. Session
# 2 took 25 steps (0.6 m/s mean, at full speed from start to stop); the garment then swung at
# 0.5 m/s when the arms stopped.
MOVE_STEPS = 40
# Mean speed of each arm during the spread (m/s): 1 cm per step, as in session 2.
SPREAD_SPEED = 0.6
# Held vertices per gripper that anchor long-range tethers (cloth.Tethers).
TETHER_ANCHORS = 4
# Tuple grasps whose pixel has no valid 4-neighbour depth take the nearest valid depth pixel
# within this radius (pixels), as a robot driver would (graspsel.grasp_at's search_radius).
DEPTH_FALLBACK_RADIUS = 3
# Unfold quality thresholds (coverage over the scene's best reference collar pair).
WELL_UNFOLDED = 0.9
QUALITY_SENSITIVITY = (0.8, 0.9, 0.95)


@dataclass
class TrialResult:
    """Outcome of one trial and the quantities it was judged on.

    Attributes:
        success: the paper's criterion read literally: both grippers hold at the end, the
            garment is off the hanger, and the unfold completed with the collar above the hem
            and the front facing the robot.
        held: per gripper, whether it still holds cloth at the end.
        off_hanger: no vertex is left in the clip and no cloth rests on the bar.
        unfolded: the spread was performed with both holding, collar above the hem, front
            facing the robot.
        coverage: visible front body (sleeves excluded) seen from the robot along base x,
            occlusion counted, over its flat area.
        upright: mean height of the collar above the mean height of the front hem, metres.
        facing: area-weighted mean of the front panel normal's -x component.
        spread: final distance between the jaw centres, metres.
        spread_goal: the distance the spread aimed at (taut or the arm limit), metres.
        collar_spread: spread over the straight flat-pattern distance between the bites.
        pinch_area: per gripper, cloth area between the pads at closing (square metres).
        grasp_points: (2, 3) grasp points in the base frame.
        failure: a short reason when not successful.
        quality: coverage over ``reference_coverage`` when one was given, else None.
        well_unfolded: quality at least WELL_UNFOLDED (None without a reference).
        settled: the garment reached REST_SPEED before scoring (else the time limit did);
            False, with NaN speeds, when a grasp was lost (nothing is waited for then).
        speed_rms: root-mean-square vertex speed when scored (over SPEED_WINDOW steps), m/s.
        speed_max: largest vertex speed when scored, m/s.
        settle_seconds: simulated time the arms held still before scoring (0 when a grasp
            was lost), seconds.
        jaw: per gripper, what the jaws did ("edge", "fold", "edge+fold", "pushed away",
            "nothing between the jaws", "no depth").
        layers: per gripper, layers taken.
        slipped: per gripper, the phase in which it slipped ("" when it did not).
        stuck: the clip still held the garment at the end of the motion.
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
    spread_goal: float = float("nan")
    quality: float | None = None
    well_unfolded: bool | None = None
    settled: bool = False
    speed_rms: float = float("nan")
    speed_max: float = float("nan")
    settle_seconds: float = 0.0
    jaw: tuple[str, str] = ("", "")
    layers: tuple[int, int] = (0, 0)
    slipped: tuple[str, str] = ("", "")
    stuck: bool = False
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return float(v) if v is not None and np.isfinite(v) else None

        return {
            "success": bool(self.success),
            "held": [bool(h) for h in self.held],
            "off_hanger": bool(self.off_hanger),
            "unfolded": bool(self.unfolded),
            "coverage": float(self.coverage),
            "quality": num(self.quality),
            "well_unfolded": None if self.well_unfolded is None else bool(self.well_unfolded),
            "upright": float(self.upright),
            "facing": float(self.facing),
            "spread": num(self.spread),
            "spread_goal": num(self.spread_goal),
            "collar_spread": float(self.collar_spread),
            "pinch_area": [float(a) for a in self.pinch_area],
            "jaw": list(self.jaw),
            "layers": [int(n) for n in self.layers],
            "slipped": list(self.slipped),
            "stuck": bool(self.stuck),
            "settled": bool(self.settled),
            "speed_rms": num(self.speed_rms),
            "speed_max": num(self.speed_max),
            "settle_seconds": float(self.settle_seconds),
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


def _pose_of(grasp: Any, scene: Any, fallback: int) -> np.ndarray | None:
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
    import graspsel

    # The core's own pose code (SPEC §2.5 depth, then the nearest valid depth within
    # ``fallback`` pixels); None: the robot has no depth there and cannot go.
    g = graspsel.grasp_at(
        scene.depth,
        min(round(u), w - 1),
        min(round(v), h - 1),
        (du, dv),
        camera=scene.camera,
        T_base_camera=scene.T_base_camera,
        search_radius=int(fallback),
    )
    return None if g is None else np.asarray(g.pose, dtype=float)


def _samples(x: np.ndarray, tri: np.ndarray, n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Points spread over every triangle (a barycentric lattice) and their triangle index."""
    bary = (
        np.array([(i, j, n - i - j) for i in range(n + 1) for j in range(n + 1 - i)], dtype=float)
        / n
    )
    bary = (bary + 1.0 / (3 * n)) / (1.0 + 1.0 / n)  # pull the lattice off the edges
    pts = np.einsum("kb,tbd->tkd", bary, x[tri])
    return pts.reshape(-1, 3), np.repeat(np.arange(len(tri)), len(bary))


@dataclass
class Bite:
    """What one gripper's jaws closed on.

    Attributes:
        vertices: the vertices held (pinned to the gripper).
        area: cloth area between the pads, square metres.
        layers: layers taken.
        kind: "edge", "fold", "edge+fold", "pushed away" or "nothing between the jaws".
    """

    vertices: np.ndarray
    area: float
    layers: int
    kind: str


def _triangle_adjacency(tri: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pairs of triangles sharing an edge, and the boundary edges (used by one triangle)."""
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    e.sort(axis=1)
    owner = np.tile(np.arange(len(tri)), 3)
    uniq, inverse, counts = np.unique(e, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    order = np.argsort(inverse, kind="stable")
    inv_s, own_s = inverse[order], owner[order]
    same = inv_s[1:] == inv_s[:-1]
    pairs = np.stack([own_s[:-1][same], own_s[1:][same]], axis=1)
    return pairs, uniq[counts == 1], uniq


def jaw_bite(x: np.ndarray, tri: np.ndarray, pose: np.ndarray) -> Bite:
    """Close the jaws at ``pose`` and decide what they hold.

    The fingertips go OVERSHOOT past the grasp point along the approach. The cloth between the
    open pads (JAW_OPEN either side of the mid-plane, FINGER_WIDTH wide, FINGER_LENGTH back from
    the tips) is split into layers (pieces connected between the jaws). The fingers meet the
    layers in order of their mean depth along base x (the direction the robot reaches in);
    layers within CLOTH_THICKNESS of the front-most one are met together. A layer met is taken
    when it has a free edge or a fold (two adjacent triangles turned by more than FOLD_ANGLE)
    between the jaws, where the rear finger can get behind it. When none of the layers met has
    either, they span the jaws like a sheet: the fingers push them away and reach nothing
    behind them. The next layer behind is taken too when it also ends or folds between the
    jaws (MAX_LAYERS in all). Slivers under MIN_LAYER_AREA at the jaws' corners that neither
    end nor fold there are brushed past.

    Args:
        x: (N, 3) vertex positions.
        tri: (M, 3) triangles.
        pose: the 4x4 grasp pose (z = approach, x = closing axis).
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
    empty = np.zeros(0, dtype=np.int64)
    if not inside.any():
        return Bite(empty, 0.0, 0, "nothing between the jaws")
    e1 = x[tri[:, 1]] - x[tri[:, 0]]
    e2 = x[tri[:, 2]] - x[tri[:, 0]]
    cr = np.cross(e1, e2)
    area = 0.5 * np.linalg.norm(cr, axis=1)
    per_sample = area / (len(pts) / len(tri))
    in_tri = np.unique(t[inside])
    tri_area = np.bincount(t[inside], per_sample[t[inside]], len(tri))
    # Layers: connected components of the triangles between the jaws.
    pairs, boundary, _ = _triangle_adjacency(tri)
    sel = np.zeros(len(tri), dtype=bool)
    sel[in_tri] = True
    pairs = pairs[sel[pairs[:, 0]] & sel[pairs[:, 1]]]
    from graspsel._optional import require

    sparse = require("scipy.sparse")
    csgraph = require("scipy.sparse.csgraph")
    pos = np.full(len(tri), -1)
    pos[in_tri] = np.arange(len(in_tri))
    g = sparse.coo_matrix(
        (np.ones(len(pairs)), (pos[pairs[:, 0]], pos[pairs[:, 1]])),
        shape=(len(in_tri), len(in_tri)),
    )
    n_comp, comp = csgraph.connected_components(g, directed=False)
    # Free edges: boundary edges of the garment mesh that pass between the jaws (sampled
    # every eighth of their length).
    s8 = np.linspace(0.0, 1.0, 9)[:, None, None]
    edge_pts = x[boundary[:, 0]][None] * (1 - s8) + x[boundary[:, 1]][None] * s8
    el = (edge_pts - p) @ R
    edge_in = (
        (np.abs(el[..., 0]) <= JAW_OPEN)
        & (np.abs(el[..., 1]) <= FINGER_WIDTH / 2)
        & (el[..., 2] <= OVERSHOOT)
        & (el[..., 2] >= OVERSHOOT - FINGER_LENGTH)
    ).any(axis=0)
    vert_of_edge_in = np.zeros(len(x), dtype=bool)
    vert_of_edge_in[boundary[edge_in].ravel()] = True
    normal = cr / np.maximum(2 * area, 1e-12)[:, None]
    cos_fold = np.cos(FOLD_ANGLE)
    layers = []
    for c in range(n_comp):
        members = in_tri[comp == c]
        has_edge = bool((vert_of_edge_in[tri[members]].sum(axis=1) >= 2).any())
        mp = pairs[(comp[pos[pairs[:, 0]]] == c)]
        has_fold = bool(((normal[mp[:, 0]] * normal[mp[:, 1]]).sum(axis=1) < cos_fold).any())
        # How far behind the grasp point (along base x, away from the robot) the layer lies.
        depth = float(np.mean(pts[inside][comp[pos[t[inside]]] == c, 0]) - p[0])
        layers.append((depth, members, has_edge, has_fold, float(tri_area[members].sum())))
    layers.sort(key=lambda item: item[0])
    # The fingers meet the layers in order of depth. Layers side by side (within a cloth
    # thickness of the front-most one) are met together; a finger gets behind those of them
    # that end or fold between the jaws. If none does, they are a sheet across the jaws: pushed
    # away, and nothing behind them is reached. Behind them, the next layer is taken too when it
    # also ends or folds there (MAX_LAYERS in all).
    # A sliver that neither ends nor folds between the jaws is brushed past: it is in nobody's
    # way.
    solid = [item for item in layers if item[4] >= MIN_LAYER_AREA or item[2] or item[3]]
    taken, kinds = [], set()
    if solid:
        front = solid[0][0]
        group = [item for item in solid if item[0] <= front + CLOTH_THICKNESS]
        behind = [item for item in solid if item[0] > front + CLOTH_THICKNESS]
        order = [item for item in group if item[2] or item[3]]
        if order and behind:
            order.append(behind[0])
        for _, members, has_edge, has_fold, a in order:
            if not (has_edge or has_fold) or len(taken) == MAX_LAYERS:
                break
            taken.append((members, a))
            kinds |= {"edge"} if has_edge else set()
            kinds |= {"fold"} if has_fold else set()
    if not taken:
        return Bite(empty, 0.0, 0, "pushed away")
    members = np.concatenate([m for m, _ in taken])
    caught_area = float(sum(a for _, a in taken))
    verts = np.unique(tri[members].ravel())
    # Only vertices near the pads are held rigidly; the rest of a caught triangle hangs on.
    vl = (x[verts] - p) @ R
    near = (
        (np.abs(vl[:, 0]) <= JAW_OPEN + 0.01)
        & (np.abs(vl[:, 1]) <= FINGER_WIDTH / 2 + 0.015)
        & (vl[:, 2] <= OVERSHOOT + 0.015)
        & (vl[:, 2] >= OVERSHOOT - FINGER_LENGTH - 0.015)
    )
    kind = "+".join(k for k in ("edge", "fold") if k in kinds)
    return Bite(verts[near] if near.any() else verts, caught_area, len(taken), kind)


def motion_profile(tau: float) -> float:
    """Share of a motion done at time share ``tau`` in [0, 1]: the minimum-jerk profile
    10 t^3 - 15 t^4 + 6 t^5, which starts and stops with zero velocity and acceleration."""
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)


def hold_capacity(area: float) -> float:
    """Largest pull (N) a bite of ``area`` square metres holds before it slips out of the pads."""
    return 2.0 * PAD_FRICTION * GRIP_FORCE * min(1.0, area / PAD_AREA)


def body_triangles(garment: Any) -> np.ndarray:
    """Front-panel triangles of the body, sleeves excluded: those whose centroid lies inside
    the line from the shoulder point to the underarm point, or below the underarm."""
    p = garment.params
    tri = garment.triangles
    cen = garment.pattern[tri].mean(axis=1)
    ua_x, ua_y = p.shoulder - 0.012, -p.armhole
    sh_x, sh_y = p.shoulder, -p.shoulder_drop
    # x of the armhole line at the centroid's height (straight from shoulder to underarm).
    frac = np.clip((cen[:, 1] - sh_y) / (ua_y - sh_y), 0.0, 1.0)
    limit = sh_x + (ua_x - sh_x) * frac
    below = cen[:, 1] < ua_y
    body = below | (np.abs(cen[:, 0]) <= limit)
    return np.nonzero((garment.tri_part == FRONT) & body)[0]


def body_area(garment: Any) -> float:
    """Flat area of the front body (sleeves excluded), square metres."""
    tri = garment.triangles[body_triangles(garment)]
    pat = garment.pattern
    e1 = pat[tri[:, 1]] - pat[tri[:, 0]]
    e2 = pat[tri[:, 2]] - pat[tri[:, 0]]
    return float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())


def front_coverage(x: np.ndarray, garment: Any, resolution: float = 0.005) -> float:
    """Visible front body seen from the robot (along base +x, orthographic, rasterised at
    ``resolution``), over its flat area: occlusion by any other cloth counts, folds count once,
    the sleeves are in neither the numerator nor the denominator."""
    body = body_triangles(garment)
    tri = garment.triangles
    y, z = x[:, 1], x[:, 2]
    y0, z1 = y.min() - resolution, z.max() + resolution
    cols = int(np.ceil((y.max() - y0) / resolution)) + 2
    rows = int(np.ceil((z1 - z.min()) / resolution)) + 2
    # Orthographic view through the perspective rasteriser: scale the screen coordinates by
    # the depth, so that the divide by depth cancels and the nearest surface still wins.
    depth = 1.0 + (x[:, 0] - x[:, 0].min())
    col = (y0 - y) / resolution + cols  # the robot looks along +x: base +y is on its left
    row = (z1 - z) / resolution
    verts = np.stack([col * depth, row * depth, depth], axis=1)
    r = render.rasterize(verts, tri, (1.0, 1.0, 0.0, 0.0), (rows, cols + 2), near=0.5)
    is_body = np.zeros(len(tri) + 1, dtype=bool)
    is_body[body] = True
    seen = is_body[np.where(r.face >= 0, r.face, len(tri))].sum()
    return float(seen * resolution**2 / body_area(garment))


def _facing(x: np.ndarray, garment: Any) -> float:
    tri = garment.triangles[garment.tri_part == FRONT]
    a, b, c = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
    n = np.cross(b - a, c - a)  # pattern winding: +Z of the front = towards the viewer
    area2 = np.linalg.norm(n, axis=1)
    return float(-n[:, 0].sum() / max(area2.sum(), 1e-12))


def _hem_vertices(garment: Any) -> np.ndarray:
    """Front-panel vertices within 3 cm of the hem line (pattern Y = -length)."""
    p = garment.pattern
    front = np.unique(garment.triangles[garment.tri_part == FRONT])
    return front[p[front, 1] < -garment.params.length + 0.03]


def _geodesic(model: Any, sources: np.ndarray, allowed: np.ndarray) -> np.ndarray:
    """Shortest rest-length path from ``sources`` to every vertex over edges between
    ``allowed`` vertices (inf where unreachable)."""
    from graspsel._optional import require

    csgraph = require("scipy.sparse.csgraph")
    sparse = require("scipy.sparse")
    n = model.n
    e = model.edges
    ok = allowed[e[:, 0]] & allowed[e[:, 1]]
    graph = sparse.coo_matrix(
        (model.edge_rest[ok], (e[ok, 0], e[ok, 1])), shape=(n, n)
    ).tocsr()
    d = csgraph.dijkstra(graph, directed=False, indices=np.unique(sources))
    return np.atleast_2d(d).min(axis=0)


def trial(
    scene: Any,
    grasps: Sequence[Any],
    *,
    lift: float = 0.15,
    pull: float = 0.25,
    max_spread: float = 0.7,
    settle_steps: int = 5,
    move_steps: int = MOVE_STEPS,
    final_steps: int = MAX_SETTLE_STEPS,
    rest_speed: float = REST_SPEED,
    depth_fallback: int = DEPTH_FALLBACK_RADIUS,
    reference_coverage: float | None = None,
) -> TrialResult:
    """Grasp the scene's garment at two points, lift it off the hanger, spread it, and score it
    at rest.

    Each gripper comes in along its grasp direction (SPEC §3, 45° to base +x) and closes (see
    :func:`jaw_bite`). Both lift by ``lift`` and draw back towards the robot by ``pull``; then
    they move apart along base y until the cloth between the jaw centres along the collar and
    the front panel is taut (TAUT_RATIO) or ``max_spread`` is reached, and hold still until the
    garment is at rest. A bite slips out when its load (its share of the garment's weight, and
    TAUT_FORCE once taut) exceeds :func:`hold_capacity`. The clip lets a vertex go when it is
    lifted CLIP_LIP out of it or dragged CLIP_PULL sideways; a garment still clipped at the end
    is reported stuck.

    Args:
        scene: a ``graspsel.synth.Scene``.
        grasps: two grasps, ``graspsel.Grasp`` objects or ``(u, v, du, dv)`` tuples (pixel and
            unit outward image direction); a tuple's 3-D point comes from the sensor depth.
        lift: lift height, metres.
        pull: distance drawn back towards the robot, metres.
        max_spread: largest distance between the grippers (the arms' limit), metres.
        settle_steps: simulation steps after closing.
        move_steps: steps for the lift and for the draw-back.
        final_steps: most steps spent waiting for rest after the spread.
        rest_speed: RMS vertex speed (m/s) under which the garment counts as at rest.
        depth_fallback: pixel radius of the depth fallback for tuple grasps (0 = none).
        reference_coverage: the scene's best reference coverage, for the unfold quality.
    """
    if len(grasps) != 2:
        raise ValueError(f"grasps must hold two grasps (one per arm), got {len(grasps)}")
    if lift < 0 or pull < 0 or max_spread <= 0:
        raise ValueError("lift and pull must be non-negative and max_spread positive")
    if final_steps < 1 or rest_speed <= 0:
        raise ValueError("final_steps must be at least 1 and rest_speed positive")
    state = scene.state
    g = state.garment
    model = state.model
    x = state.x.copy()
    v = np.zeros_like(x)
    poses = [_pose_of(gr, scene, depth_fallback) for gr in grasps]
    points = np.array([p[:3, 3] if p is not None else np.full(3, np.nan) for p in poses])
    bites = [
        jaw_bite(x, g.triangles, pose)
        if pose is not None
        else Bite(np.zeros(0, dtype=np.int64), 0.0, 0, "no depth")
        for pose in poses
    ]
    caught = [b.vertices for b in bites]
    # A vertex caught by both grippers belongs to the first.
    if len(caught[0]) and len(caught[1]):
        caught[1] = np.setdiff1d(caught[1], caught[0])
    holding = [len(c) > 0 for c in caught]
    slipped = ["", ""]

    # The clip (cloth.Clip): a seated vertex is held sideways by the clip and from below by the
    # bar; it leaves the clip when lifted out of it, when dragged farther than the clip's jaws
    # reach, or when the cloth next to it is pulled out of the jaws (an edge stretched by
    # CLIP_PULL).
    clip = cloth.Clip(model, state.hang, x[state.hang], CLIP_LIP, CLIP_PULL).compiled()
    kernel = cloth.Kernel.of(model)
    steps_run = 0

    caps = state.hanger.capsules
    centres = np.array([x[c].mean(axis=0) if len(c) else points[k] for k, c in enumerate(caught)])
    current = np.zeros((2, 3))
    mass = 1.0 / model.inv_mass
    weight = float(mass.sum() * 9.81)

    def pins_now() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        held = [caught[k] if holding[k] else np.zeros(0, dtype=np.int64) for k in range(2)]
        pins = np.concatenate(held)
        owner = np.concatenate([np.full(len(c), k) for k, c in enumerate(held)]).astype(int)
        return pins, owner, x[pins] - current[owner]

    def anchors() -> np.ndarray:
        # Tethers to a few held vertices per gripper carry the cloth as well as tethers to all
        # of them, at a fraction of the cost.
        out = [c[:: max(1, len(c) // TETHER_ANCHORS)] for k, c in enumerate(caught) if holding[k]]
        return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)

    pins, owner, start = pins_now()
    tethers = cloth.make_tethers(model, anchors()) if len(pins) else None

    def release(k: int, phase: str) -> None:
        nonlocal pins, owner, start, tethers
        holding[k] = False
        slipped[k] = phase
        pins, owner, start = pins_now()
        tethers = cloth.make_tethers(model, anchors()) if len(pins) else None

    def run(offsets: np.ndarray, steps: int, damping: float = 0.02) -> None:
        nonlocal x, v, steps_run
        begin = current.copy()
        for k in range(steps):
            tau = (k + 1) / steps
            target = begin + (offsets - begin) * (motion_profile(tau) if SMOOTH_MOTION else tau)
            # The compiled step (cloth.Kernel): cloth.step's arithmetic with the trial's contact
            # model (averaged pushes, no velocity damping of touching vertices).
            x, v = kernel.step(
                x,
                v,
                pinned=pins,
                pinned_pos=start + target[owner] if len(pins) else None,
                capsules=caps,
                clip=clip,
                tethers=tethers,
                damping=damping,
                friction=CLOTH_FRICTION,
                prestabilize=PRESTABILIZE,
                detect_every_substep=DETECT_EVERY_SUBSTEP,
                mass_weighted_contacts=MASS_WEIGHTED_CONTACTS,
                conserve_momentum=CONSERVE_MOMENTUM,
            )
            steps_run += 1
            current[:] = target

    def loads(extra: float = 0.0) -> list[float]:
        # Each holding gripper carries the weight of the cloth nearer to it along the garment
        # (all of it when it holds alone), plus ``extra`` pulling sideways.
        if not any(holding):
            return [0.0, 0.0]
        if all(holding):
            everything = np.ones(model.n, dtype=bool)
            da = _geodesic(model, caught[0], everything)
            db = _geodesic(model, caught[1], everything)
            share = [float(mass[da <= db].sum()), float(mass[da > db].sum())]
        else:
            share = [float(mass.sum()) if holding[k] else 0.0 for k in range(2)]
        return [float(np.hypot(s * 9.81, extra)) if h else 0.0 for h, s in zip(holding, share)]

    def check_slip(phase: str, extra: float = 0.0) -> None:
        for k, load in enumerate(loads(extra)):
            if holding[k] and load > hold_capacity(bites[k].area):
                release(k, phase)

    run(current.copy(), settle_steps)
    up = np.array([0.0, 0.0, lift])
    run(np.stack([up, up]), move_steps)
    check_slip("lift")
    back = up + np.array([-pull, 0.0, 0.0])
    run(np.stack([back, back]), move_steps)
    check_slip("pull")
    both_before_spread = all(holding)

    # Spread along base y, away from each other, until the cloth between the bites along the
    # collar and the front panel is taut, or the arms' limit.
    collar_flat = 0.0
    path = np.inf
    goal = float("nan")
    if both_before_spread:
        ca, cb = (g.pattern[c].mean(axis=0) for c in caught)
        collar_flat = float(np.linalg.norm(ca - cb))
        allowed = np.zeros(model.n, dtype=bool)
        allowed[g.triangles[(g.tri_part == FRONT) | (g.tri_part == COLLAR)].ravel()] = True
        dist = _geodesic(model, caught[0], allowed | np.isin(np.arange(model.n), caught[0]))
        reach = dist[caught[1]]
        path = float(reach.min()) if np.isfinite(reach).any() else np.inf
        # Cloth elsewhere (the back, round the neck) may be shorter still; it goes taut first,
        # and no spread beyond it is possible without stretching the cloth.
        anywhere = _geodesic(model, caught[0], np.ones(model.n, dtype=bool))[caught[1]].min()
        path = min(path, float(anywhere))
        # The jaw centres are the bites' centres; the path runs between them, so add the
        # distances from each centre to the nearest caught vertex (a few mm).
        pos = centres + current
        side = np.sign(pos[1, 1] - pos[0, 1]) or 1.0
        sep = abs(pos[1, 1] - pos[0, 1])
        other = float(np.linalg.norm(pos[1, [0, 2]] - pos[0, [0, 2]]))
        taut = TAUT_RATIO * path if np.isfinite(path) else np.inf
        # The grippers move along y only; the straight distance is the hypotenuse.
        goal_y = np.sqrt(max(taut**2 - other**2, 0.0)) if np.isfinite(taut) else np.inf
        goal_y = min(goal_y, max_spread)
        goal = float(np.hypot(max(goal_y, sep), other))
        extra_half = max(goal_y - sep, 0.0) / 2
        n_spread = max(1, int(np.ceil(extra_half / (SPREAD_SPEED / 60.0))))
        spread_to = current.copy()
        spread_to[0, 1] -= side * extra_half
        spread_to[1, 1] += side * extra_half
        run(spread_to, n_spread)
        reached_taut = np.isfinite(taut) and goal_y < max_spread
        check_slip("spread", TAUT_FORCE if reached_taut else 0.0)
    # Hold still until the garment is at rest (or the time limit). A trial that has lost a
    # grasp has failed whatever the garment does next: it is not waited for.
    settled = False
    both_held_at_hold = all(holding)
    used = 0 if both_held_at_hold else final_steps
    speeds = np.full(model.n, np.nan)
    history = []
    dt = 1.0 / 60.0
    while used < final_steps:
        chunk = min(SPEED_WINDOW, final_steps - used)
        before = x.copy()
        run(current.copy(), chunk, damping=SETTLE_DAMPING)
        used += chunk
        speeds = np.linalg.norm(x - before, axis=1) / (chunk * dt)
        history.append(float(np.sqrt(np.mean(speeds**2))))
        if history[-1] < rest_speed:
            settled = True
            break
    speed_rms = float(np.sqrt(np.mean(speeds**2)))
    speed_max = float(np.max(speeds))

    final = np.array(
        [x[c].mean(axis=0) if len(c) else centres[k] + current[k] for k, c in enumerate(caught)]
    )
    spread = float(np.linalg.norm(final[0] - final[1]))
    held = tuple(bool(h) for h in holding)
    # Off the hanger: nothing left in the clip, and no cloth lying on the bar.
    bar = state.hanger.capsules[0]
    ab = bar.b - bar.a
    tt = np.clip(((x - bar.a) @ ab) / (ab @ ab), 0, 1)
    dist_bar = np.linalg.norm(x - (bar.a + tt[:, None] * ab), axis=1)
    on_bar = (dist_bar < bar.radius + model.thickness) & (x[:, 2] > bar.a[2])
    seated = clip.seated
    stuck = bool(seated.any())
    off = (not stuck) and not on_bar.any()
    coverage = front_coverage(x, g)
    collar_z = x[g.vertex_part == COLLAR, 2].mean()
    hem_z = x[_hem_vertices(g), 2].mean()
    upright = float(collar_z - hem_z)
    facing = _facing(x, g)
    unfolded = both_before_spread and all(held) and upright > 0 and facing > 0
    success = all(held) and off and unfolded
    if not all(bool(len(c)) for c in caught):
        failure = "grasp missed"
    elif not all(held):
        failure = "slipped"
    elif not off:
        failure = "stuck on the hanger" if stuck else "still on the hanger"
    elif not unfolded:
        failure = "not unfolded"
    else:
        failure = ""
    quality = well = None
    if reference_coverage is not None and reference_coverage > 0:
        quality = float(coverage / reference_coverage) if success else 0.0
        well = bool(success and quality >= WELL_UNFOLDED)
    return TrialResult(
        success=bool(success),
        held=(bool(held[0]), bool(held[1])),
        off_hanger=bool(off),
        unfolded=bool(unfolded),
        coverage=coverage,
        upright=upright,
        facing=facing,
        spread=spread,
        spread_goal=goal,
        collar_spread=spread / collar_flat if collar_flat > 0 else 0.0,
        pinch_area=(float(bites[0].area), float(bites[1].area)),
        grasp_points=points,
        failure=failure,
        quality=quality,
        well_unfolded=well,
        settled=settled,
        speed_rms=speed_rms,
        speed_max=speed_max,
        settle_seconds=(used - (0 if both_held_at_hold else final_steps)) / 60.0,
        jaw=(bites[0].kind, bites[1].kind),
        layers=(bites[0].layers, bites[1].layers),
        slipped=(slipped[0], slipped[1]),
        stuck=stuck,
        extra={
            "final_positions": x,
            "final_velocities": v,
            "weight": weight,
            "speed_history": history,
            "seated": state.hang[seated],
            "steps": steps_run,
        },
    )
