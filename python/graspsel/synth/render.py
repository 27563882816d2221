"""A vectorised z-buffer rasteriser in numpy: per-pixel face ids, barycentrics and depth, and
the shading, textures and background of a hanging-garment scene."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Triangles are rasterised in chunks so that the candidate pixels of a chunk stay within a few
# tens of megabytes whatever the image size.
_CHUNK_PIXELS = 2_000_000


@dataclass
class Raster:
    """What a z-buffer pass leaves per pixel.

    Attributes:
        face: (H, W) int64 index of the visible triangle, -1 where none.
        bary: (H, W, 3) float64 perspective-correct barycentric coordinates in that triangle.
        depth: (H, W) float64 optical-axis depth in metres, inf where no triangle.
    """

    face: np.ndarray
    bary: np.ndarray
    depth: np.ndarray


def rasterize(
    vertices: np.ndarray,
    triangles: np.ndarray,
    intrinsics: tuple[float, float, float, float],
    size: tuple[int, int],
    near: float = 0.05,
) -> Raster:
    """Rasterise triangles given in the camera's optical frame (x right, y down, z forward).

    Pixel (u, v) samples the image point at its centre, (u, v) in pixel coordinates (SPEC §1).

    Args:
        vertices: (N, 3) points in the optical frame, metres.
        triangles: (M, 3) vertex indices.
        intrinsics: fx, fy, cx, cy in pixels.
        size: (height, width).
        near: triangles with a vertex closer than this are dropped.
    """
    fx, fy, cx, cy = intrinsics
    height, width = size
    face = np.full(height * width, -1, dtype=np.int64)
    zbuf = np.full(height * width, np.inf)
    bary = np.zeros((height * width, 3))
    if len(triangles) == 0:
        return Raster(face.reshape(size), bary.reshape(height, width, 3), zbuf.reshape(size))
    z = vertices[:, 2]
    safe_z = np.where(z > near, z, 1.0)
    u = fx * vertices[:, 0] / safe_z + cx
    v = fy * vertices[:, 1] / safe_z + cy
    tz = z[triangles]
    keep = (tz > near).all(axis=1)
    tu, tv = u[triangles], v[triangles]
    x0 = np.clip(np.ceil(tu.min(axis=1)), 0, width).astype(np.int64)
    x1 = np.clip(np.floor(tu.max(axis=1)), -1, width - 1).astype(np.int64)
    y0 = np.clip(np.ceil(tv.min(axis=1)), 0, height).astype(np.int64)
    y1 = np.clip(np.floor(tv.max(axis=1)), -1, height - 1).astype(np.int64)
    bw = np.maximum(x1 - x0 + 1, 0)
    bh = np.maximum(y1 - y0 + 1, 0)
    # Signed double area; degenerate (edge-on) triangles cover nothing.
    area = (tu[:, 1] - tu[:, 0]) * (tv[:, 2] - tv[:, 0]) - (tu[:, 2] - tu[:, 0]) * (
        tv[:, 1] - tv[:, 0]
    )
    keep &= (bw > 0) & (bh > 0) & (np.abs(area) > 1e-12)
    idx = np.nonzero(keep)[0]
    counts = (bw * bh)[idx]
    bounds = np.searchsorted(
        np.cumsum(counts), np.arange(_CHUNK_PIXELS, counts.sum(), _CHUNK_PIXELS)
    )
    for chunk in np.split(idx, bounds):
        if len(chunk) == 0:
            continue
        n_pix = (bw * bh)[chunk]
        t = np.repeat(chunk, n_pix)
        local = np.arange(int(n_pix.sum())) - np.repeat(np.cumsum(n_pix) - n_pix, n_pix)
        px = x0[t] + local % bw[t]
        py = y0[t] + local // bw[t]
        fu, fv = px.astype(np.float64), py.astype(np.float64)
        ua, ub, uc = tu[t, 0], tu[t, 1], tu[t, 2]
        va, vb, vc = tv[t, 0], tv[t, 1], tv[t, 2]
        inv_area = 1.0 / area[t]
        w0 = ((ub - fu) * (vc - fv) - (uc - fu) * (vb - fv)) * inv_area
        w1 = ((uc - fu) * (va - fv) - (ua - fu) * (vc - fv)) * inv_area
        w2 = 1.0 - w0 - w1
        inside = (w0 >= -1e-9) & (w1 >= -1e-9) & (w2 >= -1e-9)
        t, px, py = t[inside], px[inside], py[inside]
        w = np.stack([w0[inside], w1[inside], w2[inside]], axis=1)
        # Perspective-correct: 1/z is affine in screen space.
        inv_z = w / tz[t]
        inv_depth = inv_z.sum(axis=1)
        depth = 1.0 / inv_depth
        pix = py * width + px
        # Nearest surface per pixel: sort by (pixel, depth), keep the first of each pixel;
        # ties keep the lower triangle index, so the result does not depend on the chunking.
        order = np.lexsort((t, depth, pix))
        pix_s = pix[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = pix_s[1:] != pix_s[:-1]
        win = order[first]
        wp = pix[win]
        closer = depth[win] < zbuf[wp]
        win, wp = win[closer], wp[closer]
        zbuf[wp] = depth[win]
        face[wp] = t[win]
        bary[wp] = inv_z[win] / inv_depth[win, None]
    return Raster(face.reshape(size), bary.reshape(height, width, 3), zbuf.reshape(size))


def vertex_normals(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Area-weighted unit vertex normals."""
    a, b, c = (vertices[triangles[:, k]] for k in range(3))
    fn = np.cross(b - a, c - a)
    vn = np.zeros_like(vertices)
    for k in range(3):
        for axis in range(3):
            vn[:, axis] += np.bincount(triangles[:, k], fn[:, axis], len(vertices))
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-12)


def interpolate(values: np.ndarray, triangles: np.ndarray, raster: Raster) -> np.ndarray:
    """Per-pixel interpolation of per-vertex ``values`` (N, C); zero where no face."""
    hit = raster.face >= 0
    out = np.zeros((*raster.face.shape, values.shape[1]))
    tri = triangles[raster.face[hit]]
    w = raster.bary[hit]
    out[hit] = (values[tri] * w[..., None]).sum(axis=1)
    return out


def box_mesh(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and triangles of an axis-aligned box."""
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], dtype=float)
    verts = lo + corners * (hi - lo)
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    tris = np.array([t for a, b, c, d in quads for t in ((a, b, c), (a, c, d))], dtype=np.int64)
    return verts, tris


def capsule_mesh(a: np.ndarray, b: np.ndarray, radius: float, sides: int = 10) -> tuple:
    """A closed cylinder from a to b, standing in for a capsule in the image."""
    axis = b - a
    axis_n = axis / np.linalg.norm(axis)
    ref = np.array([0.0, 0.0, 1.0]) if abs(axis_n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(axis_n, ref)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis_n, e1)
    ang = np.linspace(0, 2 * np.pi, sides, endpoint=False)
    ring = radius * (np.cos(ang)[:, None] * e1 + np.sin(ang)[:, None] * e2)
    verts = np.concatenate([a + ring, b + ring, [a, b]])
    k = np.arange(sides)
    k1 = (k + 1) % sides
    side = np.concatenate(
        [np.stack([k, k1, sides + k1], 1), np.stack([k, sides + k1, sides + k], 1)]
    )
    caps = np.concatenate(
        [
            np.stack([np.full(sides, 2 * sides), k1, k], 1),
            np.stack([np.full(sides, 2 * sides + 1), sides + k, sides + k1], 1),
        ]
    )
    return verts, np.concatenate([side, caps]).astype(np.int64)


def value_noise(shape: tuple[int, int], scale: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth noise in [0, 1] with features about ``scale`` pixels wide (bilinear lattice)."""
    h, w = shape
    gh, gw = int(np.ceil(h / scale)) + 2, int(np.ceil(w / scale)) + 2
    grid = rng.random((gh, gw))
    y = np.arange(h) / scale
    x = np.arange(w) / scale
    y0, x0 = np.floor(y).astype(int), np.floor(x).astype(int)
    fy, fx = y - y0, x - x0
    fy, fx = fy * fy * (3 - 2 * fy), fx * fx * (3 - 2 * fx)  # smoothstep
    g00 = grid[np.ix_(y0, x0)]
    g01 = grid[np.ix_(y0, x0 + 1)]
    g10 = grid[np.ix_(y0 + 1, x0)]
    g11 = grid[np.ix_(y0 + 1, x0 + 1)]
    top = g00 + (g01 - g00) * fx[None]
    bot = g10 + (g11 - g10) * fx[None]
    return top + (bot - top) * fy[:, None]


def fabric_print(
    coords: np.ndarray, kind: str, period: float, angle: float, phase: float
) -> np.ndarray:
    """Print mask in [0, 1] at material coordinates (..., 2), metres.

    Args:
        coords: material (pattern) coordinates.
        kind: "plain", "stripes", "checks" or "dots".
        period: repeat length of the print, metres.
        angle: orientation of the print, radians.
        phase: offset in periods.
    """
    c, s = np.cos(angle), np.sin(angle)
    a = (coords[..., 0] * c + coords[..., 1] * s) / period + phase
    b = (-coords[..., 0] * s + coords[..., 1] * c) / period + phase
    if kind == "plain":
        return np.zeros(coords.shape[:-1])
    if kind == "stripes":
        return (np.mod(a, 1.0) < 0.35).astype(float)
    if kind == "checks":
        return ((np.floor(a) + np.floor(b)) % 2 == 0).astype(float) * 0.7
    if kind == "dots":
        da, db = np.mod(a, 1.0) - 0.5, np.mod(b, 1.0) - 0.5
        return (da * da + db * db < 0.04).astype(float)
    raise ValueError(f"kind must be plain, stripes, checks or dots, got {kind!r}")
