"""A shirt-like garment as a labelled mesh: front and back panels, sleeves, fold-down collar."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Pixel classes of SPEC §1.
from graspsel.labels import CLOTH, INNER_EDGE, OUTER_EDGE

# Width of the outer-edge band of the collar (SPEC §1, the paper's 1.5 cm).
OUTER_BAND = 0.015

# Part ids stored per triangle (and per vertex): which piece of cloth it belongs to.
FRONT, BACK, COLLAR = 0, 1, 2


@dataclass(frozen=True)
class GarmentParams:
    """Shape of one garment, in metres, in the flat pattern plane (X right, Y up, neck at Y=0).

    Attributes:
        shoulder: half width at the shoulder points.
        shoulder_drop: how far the shoulder points sit below the neck sides.
        length: body length from the neck sides to the hem.
        hem: half width at the hem.
        armhole: depth of the underarm point below the neck line.
        sleeve_length: length of the sleeve's top seam.
        sleeve_angle: angle of the laid-flat sleeve below the horizontal, radians.
        cuff_taper: cuff width as a fraction of the armhole width.
        neck_width: half width of the neck opening.
        neck_front: depth of the front neckline.
        neck_back: depth of the back neckline.
        collar_width: width of the fold-down collar (at least 2.5 cm).
        collar_opening: gap between the collar tips at the front centre.
        spacing: target mesh edge length.
    """

    shoulder: float = 0.22
    shoulder_drop: float = 0.04
    length: float = 0.70
    hem: float = 0.23
    armhole: float = 0.21
    sleeve_length: float = 0.45
    sleeve_angle: float = 0.9
    cuff_taper: float = 0.85
    neck_width: float = 0.085
    neck_front: float = 0.11
    neck_back: float = 0.02
    collar_width: float = 0.06
    collar_opening: float = 0.03
    spacing: float = 0.025


@dataclass
class Garment:
    """Mesh of a garment in its rest (flat, layered) state.

    Attributes:
        rest: (N, 3) rest positions in the garment frame (pattern X, Y; Z = layer offset,
            + towards the viewer of the front).
        pattern: (N, 2) pattern coordinates (X, Y) of every vertex, the cloth's material frame.
        triangles: (M, 3) vertex indices.
        tri_part: (M,) FRONT, BACK or COLLAR.
        tri_label: (M,) class of each triangle (1 outer edge, 2 inner edge, 3 other cloth).
        collar_r: (N,) distance of each collar vertex from the neckline (NaN off the collar).
        vertex_part: (N,) part of each vertex (seam vertices count as FRONT).
        front_area: area of the flat front panel, square metres.
        params: the shape parameters.
        collar_grid: (n_ring, n_rows) vertex ids of the collar band, ring order (left front tip,
            round the back, right front tip) by rows (row 0 = the neckline, last = the edge).
    """

    rest: np.ndarray
    pattern: np.ndarray
    triangles: np.ndarray
    tri_part: np.ndarray
    tri_label: np.ndarray
    collar_r: np.ndarray
    vertex_part: np.ndarray
    front_area: float
    params: GarmentParams
    collar_grid: np.ndarray | None = None

    @property
    def n_vertices(self) -> int:
        return int(self.rest.shape[0])


def sample_garment_params(rng: np.random.Generator, spacing: float = 0.025) -> GarmentParams:
    """Draw a plausible shirt / medical-suit top.

    Args:
        rng: the random generator.
        spacing: mesh edge length in metres.
    """
    shoulder = rng.uniform(0.19, 0.25)
    drop = rng.uniform(0.025, 0.05)
    armhole = rng.uniform(0.18, 0.24)
    angle = rng.uniform(0.6, 1.1)
    neck_width = rng.uniform(0.07, 0.10)
    # The sleeve's lower seam must keep a positive length whatever its angle.
    a = np.array([-np.cos(angle), -np.sin(angle)])
    under = np.array([-(shoulder - 0.012), -armhole]) - np.array([-shoulder, -drop])
    min_sleeve = max(0.12, float(under @ a) + 0.05)
    collar_width = rng.uniform(0.04, 0.08)
    return GarmentParams(
        shoulder=shoulder,
        shoulder_drop=drop,
        length=rng.uniform(0.60, 0.78),
        hem=shoulder * rng.uniform(0.95, 1.10),
        armhole=armhole,
        sleeve_length=rng.uniform(min_sleeve, max(min_sleeve + 0.01, 0.55)),
        sleeve_angle=angle,
        cuff_taper=rng.uniform(0.75, 1.0),
        neck_width=neck_width,
        neck_front=rng.uniform(0.07, 0.15),
        neck_back=rng.uniform(0.015, 0.03),
        collar_width=collar_width,
        collar_opening=rng.uniform(0.0, 0.06),
        spacing=spacing,
    )


def _polyline(points: np.ndarray, spacing: float) -> np.ndarray:
    """Resample a polyline at about ``spacing``, keeping both end points."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    n = max(1, round(s[-1] / spacing))
    t = np.linspace(0.0, s[-1], n + 1)
    return np.stack([np.interp(t, s, points[:, 0]), np.interp(t, s, points[:, 1])], axis=1)


def _neck_curve(half_width: float, depth: float, spacing: float) -> np.ndarray:
    """Neckline from the right neck side through the centre to the left side, sampled evenly
    by arc length.

    A parabola rather than an ellipse: a shallow ellipse turns through 90° within millimetres
    of the neck sides, which would fan the collar band out there.
    """
    x = np.linspace(half_width, -half_width, 400)
    dense = np.stack([x, -depth * (1.0 - (x / half_width) ** 2)], axis=1)
    return _polyline(dense, spacing)


def _inside(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd point-in-polygon test, vectorised over points."""
    x, y = points[:, 0:1], points[:, 1:2]
    x0, y0 = polygon[:, 0], polygon[:, 1]
    x1, y1 = np.roll(x0, -1), np.roll(y0, -1)
    crosses = (y0 > y) != (y1 > y)
    with np.errstate(divide="ignore", invalid="ignore"):
        xi = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
    return (crosses & (x < xi)).sum(axis=1) % 2 == 1


def _segment_distance(points: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Distance from each point to the closed polygon outline."""
    a = polygon
    b = np.roll(polygon, -1, axis=0)
    ab = b - a
    ap = points[:, None, :] - a[None]
    t = np.clip((ap * ab).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12), 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=2).min(axis=1)


def _triangulate(boundary: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Conforming triangulation of a simple polygon: its outline points plus an inner lattice.

    Returns:
        points (P, 2) with the boundary points first, in their given order, and triangles.
    """
    from graspsel._optional import require

    spatial = require("scipy.spatial")
    lo, hi = boundary.min(axis=0), boundary.max(axis=0)
    # A triangular lattice gives near-equilateral triangles.
    dy = spacing * np.sqrt(3.0) / 2.0
    rows = np.arange(lo[1], hi[1] + dy, dy)
    pts = []
    for k, y in enumerate(rows):
        xs = np.arange(lo[0] + (spacing / 2.0 if k % 2 else 0.0), hi[0] + spacing, spacing)
        pts.append(np.stack([xs, np.full_like(xs, y)], axis=1))
    grid = np.concatenate(pts)
    keep = _inside(grid, boundary)
    grid = grid[keep]
    grid = grid[_segment_distance(grid, boundary) > 0.55 * spacing]
    points = np.concatenate([boundary, grid])
    tri = spatial.Delaunay(points).simplices.astype(np.int64)
    centroid = points[tri].mean(axis=1)
    edges = np.linalg.norm(points[tri] - points[np.roll(tri, -1, axis=1)], axis=2)
    ok = _inside(centroid, boundary) & (edges.max(axis=1) < 1.9 * spacing)
    return points, tri[ok]


def _outline(p: GarmentParams) -> dict[str, np.ndarray]:
    """Corner points of the right half of the flat garment; the left half mirrors it."""
    sl = np.array([p.shoulder, -p.shoulder_drop])
    a = np.array([np.cos(p.sleeve_angle), -np.sin(p.sleeve_angle)])
    perp = np.array([-a[1], a[0]])  # rotates the sleeve axis towards the body, downwards
    if perp[1] > 0:
        perp = -perp
    ua = np.array([p.shoulder - 0.012, -p.armhole])
    width = float((ua - sl) @ perp)
    ct = sl + p.sleeve_length * a
    cb = ct + p.cuff_taper * width * perp
    return {
        "neck": np.array([p.neck_width, 0.0]),
        "shoulder": sl,
        "cuff_top": ct,
        "cuff_bottom": cb,
        "underarm": ua,
        "hem": np.array([p.hem, -p.length]),
    }


def build_garment(p: GarmentParams) -> Garment:
    """Mesh the garment described by ``p``.

    Front and back share the vertices of the shoulder, sleeve and side seams, so that the
    garment is one closed tube open at the hem, the cuffs and the neck. The collar is a band
    folded down over the neckline, stitched to it along its inner row.

    Args:
        p: the shape parameters.
    """
    if p.collar_width < OUTER_BAND + 0.01:
        raise ValueError(f"collar_width must be at least 0.025 m, got {p.collar_width}")
    if p.spacing <= 0:
        raise ValueError(f"spacing must be positive, got {p.spacing}")
    h = p.spacing
    c = _outline(p)
    mirror = np.array([-1.0, 1.0])
    # Seam from the right neck side around the right sleeve down to the hem, shared by both
    # panels; then the hem (open), the left seam, and the neckline (open, per panel).
    right_seam = np.concatenate(
        [
            _polyline(np.stack([c["neck"], c["shoulder"], c["cuff_top"]]), h)[:-1],
            _polyline(np.stack([c["cuff_top"], c["cuff_bottom"]]), h)[:-1],
            _polyline(np.stack([c["cuff_bottom"], c["underarm"], c["hem"]]), h),
        ]
    )
    # Only the cuff is open on the sleeve: its interior points belong to each panel.
    n_top = len(_polyline(np.stack([c["neck"], c["shoulder"], c["cuff_top"]]), h)) - 1
    n_cuff = len(_polyline(np.stack([c["cuff_top"], c["cuff_bottom"]]), h)) - 1
    hem = _polyline(np.stack([c["hem"], c["hem"] * mirror]), h)[1:-1]
    left_seam = (right_seam * mirror)[::-1]
    # Neck curves ordered left -> right, without the neck-side points (those are seam points).
    front_neck = _neck_curve(p.neck_width, p.neck_front, h)[::-1][1:-1]
    back_neck = _neck_curve(p.neck_width, p.neck_back, h)[::-1][1:-1]

    n_seam = len(right_seam)
    cuff_idx = np.arange(n_top + 1, n_top + n_cuff)  # interior cuff points of the right seam
    # Shared outline indices: seam points except cuff interiors; cuffs and hem are per panel.
    shared_right = np.setdiff1d(np.arange(n_seam), cuff_idx)

    vertices: list[np.ndarray] = []
    parts: list[np.ndarray] = []
    z_layer: list[np.ndarray] = []
    # Global index of each shared seam point (right seam then left seam).
    seam_points = np.concatenate([right_seam[shared_right], left_seam[(n_seam - 1) - shared_right]])
    vertices.append(seam_points)
    parts.append(np.full(len(seam_points), FRONT))
    z_layer.append(np.zeros(len(seam_points)))
    n_shared = len(seam_points)

    def seam_global(local_right: np.ndarray, left: bool) -> np.ndarray:
        pos = np.searchsorted(shared_right, local_right)
        return pos + (len(shared_right) if left else 0)

    tris: list[np.ndarray] = []
    tri_parts: list[np.ndarray] = []
    neck_globals: dict[int, np.ndarray] = {}
    offset = n_shared
    layer = 0.005
    for part, neck in ((FRONT, front_neck), (BACK, back_neck)):
        boundary = np.concatenate([right_seam, hem, left_seam, neck])
        points, tri = _triangulate(boundary, h)
        n_b = len(boundary)
        glob = np.empty(len(points), dtype=np.int64)
        # Right seam.
        local = np.arange(n_seam)
        is_shared = np.isin(local, shared_right)
        glob[local[is_shared]] = seam_global(local[is_shared], left=False)
        # Left seam, stored reversed: local index k of left_seam is right-seam index n_seam-1-k.
        start_left = n_seam + len(hem)
        mirror_idx = (n_seam - 1) - np.arange(n_seam)
        is_shared_l = np.isin(mirror_idx, shared_right)
        glob[start_left + np.arange(n_seam)[is_shared_l]] = seam_global(
            mirror_idx[is_shared_l], left=True
        )
        own = np.ones(len(points), dtype=bool)
        own[local[is_shared]] = False
        own[start_left + np.arange(n_seam)[is_shared_l]] = False
        n_own = int(own.sum())
        glob[own] = offset + np.arange(n_own)
        offset += n_own
        vertices.append(points[own])
        parts.append(np.full(n_own, part))
        z_layer.append(np.full(n_own, layer if part == FRONT else -layer))
        tris.append(glob[tri])
        tri_parts.append(np.full(len(tri), part))
        neck_globals[part] = glob[n_b - len(neck) : n_b]

    pattern = np.concatenate(vertices)
    vertex_part = np.concatenate(parts)
    zs = np.concatenate(z_layer)

    # Collar: rows at r = 0 (the neckline), interior rows, the outer-band boundary, the edge.
    cw = p.collar_width
    inner_rows = np.linspace(0.0, cw - OUTER_BAND, max(2, round((cw - OUTER_BAND) / h) + 1))
    r_rows = np.concatenate([inner_rows, [cw]])
    left_side = seam_global(np.array([0]), left=True)[0]
    right_side = seam_global(np.array([0]), left=False)[0]
    # Neck loop from the front-left collar tip, over the left shoulder, round the back, over the
    # right shoulder, to the front-right tip. Front neck points are ordered left -> right.
    fn, bn = neck_globals[FRONT], neck_globals[BACK]
    fx = pattern[fn, 0]
    gap = p.collar_opening / 2.0
    left_front = fn[fx < -gap][::-1]  # from the left tip out to the left neck side
    right_front = fn[fx > gap][::-1]  # from the right neck side in to the right tip
    ring = np.concatenate([left_front, [left_side], bn, [right_side], right_front])
    ring_pts = pattern[ring]
    ring_part = np.where(np.isin(ring, bn), BACK, FRONT)
    ring_part[np.isin(ring, [left_side, right_side])] = -1
    # Outward normal of the neckline: the mean of its two segments' normals, each turned away
    # from a point above the neck opening (both necklines lie below y = 0). Averaging segment
    # normals bisects the corner where the front and back necklines meet at the neck sides.
    seg = np.diff(ring_pts, axis=0)
    seg_n = np.stack([seg[:, 1], -seg[:, 0]], axis=1)
    seg_n /= np.linalg.norm(seg_n, axis=1, keepdims=True)
    mid = 0.5 * (ring_pts[1:] + ring_pts[:-1]) - np.array([0.0, 0.05])
    seg_n *= np.sign((seg_n * mid).sum(axis=1))[:, None]
    normal = np.concatenate([seg_n[:1], seg_n]) + np.concatenate([seg_n, seg_n[-1:]])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    n_ring, n_rows = len(ring), len(r_rows)
    ids = np.empty((n_ring, n_rows), dtype=np.int64)
    ids[:, 0] = ring
    new_pts = ring_pts[:, None, :] + r_rows[None, 1:, None] * normal[:, None, :]
    n_new = new_pts.shape[0] * new_pts.shape[1]
    ids[:, 1:] = offset + np.arange(n_new).reshape(n_ring, n_rows - 1)
    offset += n_new
    side = np.where(ring_part == BACK, -1.0, np.where(ring_part == FRONT, 1.0, 0.0))
    collar_z = np.repeat(side * (layer + 0.01), n_rows - 1)
    collar_z[np.repeat(ring_part == -1, n_rows - 1)] = 0.0
    pattern = np.concatenate([pattern, new_pts.reshape(-1, 2)])
    vertex_part = np.concatenate([vertex_part, np.full(n_new, COLLAR)])
    zs = np.concatenate([zs, collar_z])
    collar_r = np.full(len(pattern), np.nan)
    collar_r[ids[:, 1:].ravel()] = np.repeat(r_rows[None, 1:], n_ring, axis=0).ravel()
    collar_r[ring] = 0.0
    a, b = ids[:-1, :-1], ids[1:, :-1]
    c2, d = ids[:-1, 1:], ids[1:, 1:]
    quad_tris = np.concatenate(
        [np.stack([a, b, d], -1).reshape(-1, 3), np.stack([a, d, c2], -1).reshape(-1, 3)]
    )
    band = np.concatenate([np.arange(n_rows - 1)[None].repeat(n_ring - 1, 0).ravel()] * 2)
    collar_label = np.where(band == n_rows - 2, OUTER_EDGE, INNER_EDGE)

    triangles = np.concatenate([*tris, quad_tris])
    # One winding for all pieces in the pattern plane, so that vertex normals shared by the
    # collar and the panels add up instead of cancelling.
    pa, pb, pc = (pattern[triangles[:, k]] for k in range(3))
    cross = (pb[:, 0] - pa[:, 0]) * (pc[:, 1] - pa[:, 1]) - (pb[:, 1] - pa[:, 1]) * (
        pc[:, 0] - pa[:, 0]
    )
    flip = cross < 0
    triangles[flip] = triangles[flip][:, ::-1]
    tri_part = np.concatenate([*tri_parts, np.full(len(quad_tris), COLLAR)])
    tri_label = np.concatenate([np.full(sum(len(t) for t in tris), CLOTH), collar_label]).astype(
        np.uint8
    )
    rest = np.concatenate([pattern, zs[:, None]], axis=1)
    front = triangles[tri_part == FRONT]
    e1 = pattern[front[:, 1]] - pattern[front[:, 0]]
    e2 = pattern[front[:, 2]] - pattern[front[:, 0]]
    front_area = float(0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum())
    return Garment(
        rest=rest,
        pattern=pattern,
        triangles=triangles.astype(np.int64),
        tri_part=tri_part.astype(np.int8),
        tri_label=tri_label,
        collar_r=collar_r,
        vertex_part=vertex_part.astype(np.int8),
        front_area=front_area,
        params=p,
        collar_grid=ids,
    )
