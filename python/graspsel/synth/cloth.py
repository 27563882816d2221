"""Position-based dynamics for cloth in numpy (stretch and bending constraints solved
Gauss-Seidel by colour, self-collision, capsule colliders), and the trial's compiled step."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from graspsel.synth.garment import Garment

GRAVITY = np.array([0.0, 0.0, -9.81])


@dataclass(frozen=True)
class Capsule:
    """A rigid segment with a radius, for hangers and fingers.

    Attributes:
        a: one end, (3,).
        b: the other end, (3,).
        radius: metres.
    """

    a: np.ndarray
    b: np.ndarray
    radius: float


@dataclass
class ClothModel:
    """Everything the solver needs that does not change while the cloth moves.

    Attributes:
        triangles: (M, 3) vertex indices.
        inv_mass: (N,) inverse vertex masses (1/kg).
        colours: per colour, arrays (i, j, rest, k) of stretch constraints that share no
            vertex, so that one colour can be projected as a single vectorised Gauss-Seidel sweep.
        bending: (i, j, rest, k) of the bending constraints, projected Jacobi-style (averaged)
            in one pass: they are soft, so the slower convergence does not show.
        exclude: sorted codes ``i * P + j`` of collision-point pairs that touch at rest
            (neighbours on the mesh), skipped by self-collision.
        thickness: self-collision distance between collision points, metres.
        mass: total mass, kg.
        edges: (E, 2) mesh edges, for geodesic distances.
        edge_rest: (E,) their rest lengths.
    """

    triangles: np.ndarray
    inv_mass: np.ndarray
    colours: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
    bending: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    exclude: np.ndarray
    thickness: float
    mass: float
    edges: np.ndarray
    edge_rest: np.ndarray
    n_constraints: int = field(default=0)
    # Sparse operators built on first use by the averaged contact path (see _contact_operators).
    _operators: tuple | None = field(default=None, repr=False, compare=False)
    # The excluded pair codes as a lookup table (see _excluded_bits).
    _excluded_table: np.ndarray | None = field(default=None, repr=False, compare=False)
    # The compiled trial step of this model (see :class:`Kernel`), built on first use.
    _kernel: Kernel | None = field(default=None, repr=False, compare=False)

    @property
    def n(self) -> int:
        return int(self.inv_mass.shape[0])


def _edges(triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unique undirected edges and, for each, the triangles that contain it (CSR-like)."""
    e = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e.sort(axis=1)
    tri_of = np.tile(np.arange(len(triangles)), 3)
    uniq, inverse = np.unique(e, axis=0, return_inverse=True)
    return uniq, np.stack([inverse.ravel(), tri_of], axis=1)


def _bending_pairs(garment: Garment) -> np.ndarray:
    """Opposite vertices of triangle pairs that share an edge, as (i, j) pairs.

    Pairs across a seam between front and back are left out: a seam is a free hinge, only the
    cloth itself resists bending. The collar's fold onto the panels is kept, so it stays folded.
    """
    tri = garment.triangles
    uniq, inc = _edges(tri)
    order = np.argsort(inc[:, 0], kind="stable")
    inc = inc[order]
    counts = np.bincount(inc[:, 0], minlength=len(uniq))
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    pairs = []
    for c in (2, 3, 4):
        sel = np.nonzero(counts == c)[0]
        if len(sel) == 0:
            continue
        tris = np.stack([inc[starts[sel] + k, 1] for k in range(c)], axis=1)
        for a in range(c):
            for b in range(a + 1, c):
                ta, tb = tris[:, a], tris[:, b]
                same_kind = ~(
                    (garment.tri_part[ta] != garment.tri_part[tb])
                    & (garment.tri_part[ta] != 2)
                    & (garment.tri_part[tb] != 2)
                )
                edge = uniq[sel]
                opp_a = tri[ta].sum(axis=1) - edge.sum(axis=1)
                opp_b = tri[tb].sum(axis=1) - edge.sum(axis=1)
                ok = same_kind & (opp_a != opp_b)
                pairs.append(np.stack([opp_a[ok], opp_b[ok]], axis=1))
    if not pairs:
        return np.zeros((0, 2), dtype=np.int64)
    out = np.concatenate(pairs)
    out.sort(axis=1)
    return np.unique(out, axis=0)


def interlining_pairs(garment: Garment) -> np.ndarray:
    """Extra distance constraints that make the collar a stiff, interlined band, as (i, j).

    A shirt collar is two layers of cloth with an interlining between them: far stiffer in
    bending than the body cloth, and it keeps its fold over the neckline. On the collar's
    (ring x rows) grid this adds pairs two vertices apart along the ring and across the rows
    (bending over a span of two edges, which the triangle-pair bending does not reach) and
    both diagonals of every cell; and it ties each collar vertex that is not on the neckline
    or the outer edge to the nearest panel vertex under it in the flat, folded rest state (the
    fold's opening angle). The outer edge row stays untied, so the edge can lift off the panel
    as a real collar's does.
    """
    ids = garment.collar_grid
    if ids is None or ids.shape[1] < 2:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = [
        np.stack([ids[:-2].ravel(), ids[2:].ravel()], 1),
        np.stack([ids[:-1, :-1].ravel(), ids[1:, 1:].ravel()], 1),
        np.stack([ids[1:, :-1].ravel(), ids[:-1, 1:].ravel()], 1),
    ]
    if ids.shape[1] > 2:
        pairs.append(np.stack([ids[:, :-2].ravel(), ids[:, 2:].ravel()], 1))
    tied = ids[:, 1:-1].ravel()
    if len(tied):
        from graspsel._optional import require

        spatial = require("scipy.spatial")
        panel = np.nonzero(garment.vertex_part != 2)[0]
        panel = panel[~np.isin(panel, ids[:, 0])]
        # Nearest panel vertex on the collar's side of the garment (the layer it lies on).
        rest = garment.rest
        for sign in (1.0, -1.0):
            mine = tied[np.sign(rest[tied, 2]) == sign]
            under = panel[np.sign(rest[panel, 2]) == sign]
            if len(mine) == 0 or len(under) == 0:
                continue
            d, k = spatial.cKDTree(garment.pattern[under]).query(garment.pattern[mine])
            ok = d < garment.params.spacing
            pairs.append(np.stack([mine[ok], under[k[ok]]], 1))
    out = np.concatenate(pairs).astype(np.int64)
    out.sort(axis=1)
    return np.unique(out[out[:, 0] != out[:, 1]], axis=0)


def _colour(i: np.ndarray, j: np.ndarray, n: int) -> np.ndarray:
    """Greedy edge colouring: no two constraints of one colour share a vertex."""
    used = [0] * n  # bit mask of colours taken at each vertex
    colour = np.empty(len(i), dtype=np.int64)
    for k, (a, b) in enumerate(zip(i.tolist(), j.tolist())):
        taken = used[a] | used[b]
        c = (~taken & (taken + 1)).bit_length() - 1  # lowest free colour
        colour[k] = c
        used[a] |= 1 << c
        used[b] |= 1 << c
    return colour


def collision_points(x: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Vertices and triangle centroids: the points that self-collision keeps apart.

    Centroids close the holes between vertices, so that one layer cannot slip through another
    between its particles.
    """
    # (a + b + c) / 3 in this order is what ``x[triangles].mean(axis=1)`` computes, without the
    # (M, 3, 3) temporary.
    centroid = x[triangles[:, 0]] + x[triangles[:, 1]]
    centroid += x[triangles[:, 2]]
    centroid /= 3.0
    return np.concatenate([x, centroid])


def close_pairs(q: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """All pairs (i < j) of points closer than ``radius``.

    A k-d tree (scipy's, in C) is the broad phase: a numpy spatial hash gave the same pairs
    2.7x slower, and contact search is a large share of a step.

    Args:
        q: (P, 3) points.
        radius: the contact distance.
    """
    from graspsel._optional import require

    spatial = require("scipy.spatial")
    pairs = spatial.cKDTree(q).query_pairs(radius, output_type="ndarray")
    return pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)


def build_model(
    garment: Garment,
    *,
    stretch: float = 1.0,
    bend: float = 0.05,
    density: float = 0.16,
    thickness: float = 0.01,
    iterations: int = 10,
    substeps: int = 5,
    collar_bend: float | None = None,
) -> ClothModel:
    """Constraints, masses and collision exclusions of a garment.

    Args:
        garment: the mesh; rest lengths come from its flat pattern.
        stretch: stiffness of edge constraints for the whole solve, in (0, 1].
        bend: stiffness of the bending (cross-edge distance) constraints, in [0, 1].
        density: cloth mass per area, kg/m².
        thickness: self-collision distance, metres.
        iterations: constraint projections per time step (substeps x sweeps) the stiffnesses
            are meant for; a stiffness k is applied as 1 - (1 - k)^(1/iterations) per
            projection so that it does not depend on the solver settings.
        substeps: substeps per time step (the soft bending is projected once per substep).
        collar_bend: stiffness of the collar's bending and interlining constraints (see
            :func:`interlining_pairs`), solved Gauss-Seidel with the stretch constraints;
            None treats the collar as body cloth (generator version 1).
    """
    if not 0 < stretch <= 1:
        raise ValueError(f"stretch must be in (0, 1], got {stretch}")
    if not 0 <= bend <= 1:
        raise ValueError(f"bend must be in [0, 1], got {bend}")
    if density <= 0:
        raise ValueError(f"density must be positive, got {density}")
    if thickness <= 0:
        raise ValueError(f"thickness must be positive, got {thickness}")
    if iterations < 1 or substeps < 1:
        raise ValueError("iterations and substeps must be at least 1")
    if collar_bend is not None and not 0 <= collar_bend <= 1:
        raise ValueError(f"collar_bend must be in [0, 1], got {collar_bend}")
    tri = garment.triangles
    n = garment.n_vertices
    pat = garment.pattern
    uniq, _ = _edges(tri)
    bends = _bending_pairs(garment)
    stiff = np.zeros((0, 2), dtype=np.int64)
    if collar_bend is not None:
        on_collar = (garment.vertex_part[bends] == 2).any(axis=1)
        stiff = np.concatenate([bends[on_collar], interlining_pairs(garment)])
        stiff = np.unique(stiff, axis=0)
        bends = bends[~on_collar]
    n_edges = len(uniq)
    i = np.concatenate([uniq[:, 0], stiff[:, 0], bends[:, 0]])
    j = np.concatenate([uniq[:, 1], stiff[:, 1], bends[:, 1]])
    rest = np.linalg.norm(pat[i] - pat[j], axis=1)
    # The collar lies folded on the panel: its rest shape is its layered rest position, not the
    # pattern (where folded-over points coincide).
    is_bend = np.arange(len(i)) >= n_edges + len(stiff)
    is_stiff = (np.arange(len(i)) >= n_edges) & ~is_bend
    rest3 = np.linalg.norm(garment.rest[i] - garment.rest[j], axis=1)
    rest = np.where(is_bend | is_stiff, np.maximum(rest, rest3), rest)
    per_step = np.where(is_bend, substeps, iterations)
    k_step = np.where(is_bend, bend, np.where(is_stiff, collar_bend or 0.0, stretch))
    k_per_iter = 1.0 - (1.0 - k_step) ** (1.0 / per_step)
    st = ~is_bend
    colour = _colour(i[st], j[st], n)
    colours = []
    for c in range(int(colour.max()) + 1):
        sel = colour == c
        colours.append((i[st][sel], j[st][sel], rest[st][sel], k_per_iter[st][sel]))
    bending = (i[is_bend], j[is_bend], rest[is_bend], k_per_iter[is_bend])
    # Lumped masses: a third of each triangle's flat area to each of its vertices.
    e1 = pat[tri[:, 1]] - pat[tri[:, 0]]
    e2 = pat[tri[:, 2]] - pat[tri[:, 0]]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    mass = np.bincount(tri.ravel(), weights=np.repeat(area / 3.0, 3), minlength=n) * density
    inv_mass = 1.0 / np.maximum(mass, 1e-6)
    # Collision points that are already in contact at rest are neighbours, not collisions.
    q = collision_points(garment.rest, tri)
    a, b = close_pairs(q, thickness * 1.05)
    n_q = len(q)
    own = np.concatenate([np.repeat(np.arange(len(tri)) + n, 3)[:, None], tri.reshape(-1, 1)], 1)
    own.sort(axis=1)
    codes = np.concatenate([a * n_q + b, own[:, 0] * n_q + own[:, 1]])
    return ClothModel(
        triangles=tri,
        inv_mass=inv_mass,
        colours=colours,
        bending=bending,
        exclude=np.unique(codes),
        thickness=thickness,
        mass=float(mass.sum()),
        edges=uniq,
        edge_rest=rest[:n_edges],
        n_constraints=len(i),
    )


def _project_distance(p: np.ndarray, colours: Sequence) -> None:
    """One Gauss-Seidel sweep; colours hold (ij, m, rest, stiffness, w, 1/(w_i + w_j)): ij the
    m first and m second vertices of the colour's constraints, w their inverse masses as a
    column (negated for the second ones).

    One gather and one scatter per colour (its vertices are distinct); the arithmetic is that
    of ``p[i] += corr * w_i; p[j] -= corr * w_j``, bit for bit.
    """
    for ij, m, rest, k, wcat, inv_ws in colours:
        q = np.take(p, ij, axis=0)
        d = q[m:] - q[:m]
        length = np.sqrt(np.einsum("ij,ij->i", d, d))
        s = k * (length - rest) * inv_ws / np.maximum(length, 1e-9)
        d *= s[:, None]
        q += np.concatenate([d, d]) * wcat
        p[ij] = q


@dataclass(frozen=True)
class Tethers:
    """Long-range attachments (Kim, Chentanez and Müller 2012): every vertex may be no farther
    from each anchor than its geodesic rest distance along the cloth.

    Gauss-Seidel needs as many sweeps as there are edges between a vertex and the point it
    hangs from before the weight below is carried; without tethers a garment hung from one
    point stretches to several times its length near the hanger. The tethers are unilateral, so
    slack cloth is free to fold.

    Attributes:
        anchor: (T,) anchor vertex of each tether.
        vertex: (T,) tethered vertex.
        length: (T,) geodesic rest distance.
    """

    anchor: np.ndarray
    vertex: np.ndarray
    length: np.ndarray
    # The same tethers as an (anchors x vertices) table (inf where there is none), which the
    # solver projects without scatter: see :func:`make_tethers`.
    anchors: np.ndarray | None = None
    table: np.ndarray | None = None


def make_tethers(model: ClothModel, anchors: np.ndarray, slack: float = 1.02) -> Tethers:
    """Tethers from every vertex to each anchor vertex.

    Args:
        model: the cloth.
        anchors: vertex indices (pinned by hanger or grippers).
        slack: factor on the geodesic distance, allowing the stretch the cloth has anyway.
    """
    from graspsel._optional import require

    csgraph = require("scipy.sparse.csgraph")
    sparse = require("scipy.sparse")
    anchors = np.unique(np.asarray(anchors, dtype=np.int64))
    n = model.n
    e = model.edges
    graph = sparse.coo_matrix((model.edge_rest, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    geo = csgraph.dijkstra(graph, directed=False, indices=anchors)
    a = np.repeat(anchors, n)
    v = np.tile(np.arange(n), len(anchors))
    g = geo.ravel()
    ok = np.isfinite(g) & (g > 0)
    table = np.where(np.isfinite(geo) & (geo > 0), geo * slack, np.inf).reshape(len(anchors), n)
    return Tethers(
        anchor=a[ok], vertex=v[ok], length=g[ok] * slack, anchors=anchors, table=table
    )


def _project_tethers(p: np.ndarray, w: np.ndarray, t: Tethers) -> None:
    if t.table is not None:
        _project_tether_table(p, w, t.anchors, t.table)
        return
    d = p[t.vertex] - p[t.anchor]
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    over = dist > t.length
    if not over.any():
        return
    d, dist = d[over], dist[over]
    target = p[t.anchor[over]] + d * (t.length[over] / dist)[:, None]
    # A vertex tethered to several anchors takes the mean of its targets.
    vert = t.vertex[over]
    n = len(p)
    cnt = np.bincount(vert, minlength=n)
    moved = cnt > 0
    for a in range(3):
        mean = np.bincount(vert, target[:, a], n)[moved] / cnt[moved]
        p[moved, a] = np.where(w[moved] > 0, mean, p[moved, a])


def _project_tether_table(
    p: np.ndarray, w: np.ndarray, anchors: np.ndarray, table: np.ndarray
) -> None:
    """The tether projection on the (anchors x vertices) table: the same arithmetic as the
    scattered form, in the same order (a vertex's targets summed anchor by anchor)."""
    pa = p[anchors][:, None, :]
    d = p[None, :, :] - pa
    dist = np.sqrt(np.einsum("anj,anj->an", d, d))
    over = dist > table
    if not over.any():
        return
    with np.errstate(divide="ignore", invalid="ignore"):
        target = pa + d * (table / dist)[:, :, None]
    cnt = over.sum(axis=0)
    moved = cnt > 0
    total = np.where(over[:, :, None], target, 0.0).sum(axis=0)
    mean = total[moved] / cnt[moved][:, None]
    p[moved] = np.where((w[moved] > 0)[:, None], mean, p[moved])


def _project_jacobi(p: np.ndarray, w: np.ndarray, cons: tuple, n: int) -> None:
    """One averaged Jacobi pass over distance constraints that may share vertices."""
    i, j, rest, k = cons
    if len(i) == 0:
        return
    d = p[j] - p[i]
    length = np.sqrt(np.einsum("ij,ij->i", d, d))
    wi, wj = w[i], w[j]
    ws = wi + wj
    s = k * (length - rest) / np.maximum(length * ws, 1e-12)
    corr = d * s[:, None]
    cnt = np.bincount(i, minlength=n) + np.bincount(j, minlength=n)
    scale = 1.0 / np.maximum(cnt, 1)
    for a in range(3):
        p[:, a] += (np.bincount(i, corr[:, a] * wi, n) - np.bincount(j, corr[:, a] * wj, n)) * scale


def _contacts(model: ClothModel, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs of collision points near contact (within 1.5 thicknesses), found once per step
    and then kept apart in several sweeps, as PBD solvers usually do."""
    q = collision_points(p, model.triangles)
    i, j = close_pairs(q, 1.5 * model.thickness)
    if len(i) == 0 or len(model.exclude) == 0:
        return i, j
    codes = i * len(q) + j
    keep = ~_excluded_bits(model, len(q))[codes]
    return i[keep], j[keep]


def _excluded_bits(model: ClothModel, n_q: int) -> np.ndarray:
    """The excluded pair codes as a boolean table over all codes (n_q² entries, ~16 MB for a
    garment): a lookup instead of a binary search per candidate pair."""
    table = model._excluded_table
    if table is None or len(table) != n_q * n_q:
        table = np.zeros(n_q * n_q, dtype=bool)
        table[model.exclude] = True
        model._excluded_table = table
    return table


def _contact_operators(model: ClothModel) -> tuple:
    """Sparse (collision points x vertices) and (vertices x collision points) operators: the
    first gives the collision points of positions, the second gathers the corrections of the
    collision points a vertex stands for (its own and its triangles' centroids)."""
    if model._operators is None:
        from graspsel._optional import require

        sparse = require("scipy.sparse")
        n, m = model.n, len(model.triangles)
        rows = np.concatenate([np.arange(n), np.repeat(np.arange(m) + n, 3)])
        cols = np.concatenate([np.arange(n), model.triangles.ravel()])
        vals = np.concatenate([np.ones(n), np.full(3 * m, 1.0 / 3.0)])
        points = sparse.csr_matrix((vals, (rows, cols)), shape=(n + m, n))
        gather = sparse.csr_matrix((np.ones(len(rows)), (cols, rows)), shape=(n, n + m))
        model._operators = (points, gather)
    return model._operators


def _contact_pushes(
    model: ClothModel,
    q: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    x_prev: np.ndarray | None,
    friction: tuple[float, float] | None,
    points_of: Callable[[np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The candidate pairs (i, j) of collision points ``q`` closer than the cloth thickness,
    and each one's push on j (i takes its negative): half the penetration along the contact
    normal, less the sliding that friction stops (see :func:`_self_collide`); None when no
    pair touches. ``points_of(x_prev)`` gives the collision points at the substep's start."""
    d = q[j] - q[i]
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    hit = dist < model.thickness
    if not hit.any():
        return None
    i, j, d, dist = i[hit], j[hit], d[hit], dist[hit]
    normal = d / np.maximum(dist, 1e-9)[:, None]
    depth = model.thickness - dist
    push = (0.5 * depth)[:, None] * normal
    if friction is not None and x_prev is not None:
        q0 = points_of(x_prev)
        rel = (q[j] - q0[j]) - (q[i] - q0[i])
        tang = rel - np.einsum("ij,ij->i", rel, normal)[:, None] * normal
        slide = np.sqrt(np.einsum("ij,ij->i", tang, tang))
        mu_s, mu_k = friction
        keep = np.where(
            slide <= mu_s * depth, 1.0, np.minimum(mu_k * depth / np.maximum(slide, 1e-12), 1.0)
        )
        # Each side takes back half of the sliding the friction stops.
        push = push - (0.5 * keep)[:, None] * tang
    return i, j, push


def _self_collide_averaged(
    model: ClothModel,
    p: np.ndarray,
    w: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    x_prev: np.ndarray | None,
    friction: tuple[float, float] | None,
) -> np.ndarray | None:
    """:func:`_self_collide` with ``average=True``, through sparse operators (one product
    instead of a scatter per coordinate and part)."""
    points, gather = _contact_operators(model)
    q = points @ p
    contacts = _contact_pushes(model, q, i, j, x_prev, friction, lambda x: points @ x)
    if contacts is None:
        return None
    i, j, push = contacts
    n_q = len(q)
    ends = np.concatenate([j, i])
    cnt = np.bincount(ends, minlength=n_q)
    corr = np.empty((n_q, 3))
    for k in range(3):
        corr[:, k] = np.bincount(ends, np.concatenate([push[:, k], -push[:, k]]), n_q)
    corr /= np.maximum(cnt, 1)[:, None]
    times = gather @ (cnt > 0).astype(float)
    dv = (gather @ corr) / np.maximum(times, 1.0)[:, None]
    free = w > 0
    p += dv * free[:, None]
    return (times > 0) & free


def _self_collide(
    model: ClothModel,
    p: np.ndarray,
    w: np.ndarray,
    i: np.ndarray,
    j: np.ndarray,
    *,
    x_prev: np.ndarray | None = None,
    friction: tuple[float, float] | None = None,
    average: bool = False,
) -> np.ndarray | None:
    """Push apart the contact pairs (i, j) that are closer than the cloth thickness.

    Args:
        model: the cloth.
        p: (N, 3) predicted positions, changed in place.
        w: (N,) inverse masses (0 = pinned).
        i: first collision point of each candidate pair.
        j: second collision point of each candidate pair.
        x_prev: positions at the start of the substep (needed for friction).
        friction: (static, kinetic) Coulomb coefficients between touching layers, applied the
            position-based way (Macklin et al. 2014): a contact's relative sliding over the
            substep is undone when it is within the static cone (static x penetration),
            otherwise reduced by kinetic x penetration; None = frictionless.
        average: divide each vertex's correction by the number of collision points that moved
            it (its own and its triangles' centroids). Without it a vertex between two pressed
            layers gets its own push plus one per adjacent triangle, several times the
            penetration, and the contacts overshoot and jitter.

    Returns:
        a mask of the vertices that were moved, None when none was.
    """
    if average:
        return _self_collide_averaged(model, p, w, i, j, x_prev, friction)
    n = model.n
    tri = model.triangles
    q = collision_points(p, tri)
    contacts = _contact_pushes(model, q, i, j, x_prev, friction,
                               lambda x: collision_points(x, tri))
    if contacts is None:
        return None
    i, j, push = contacts
    # Each collision point spreads its correction over the vertices it stands for.
    n_q = len(q)
    corr = np.empty((n_q, 3))
    for k in range(3):
        corr[:, k] = np.bincount(j, push[:, k], n_q) - np.bincount(i, push[:, k], n_q)
    cnt = np.bincount(i, minlength=n_q) + np.bincount(j, minlength=n_q)
    corr /= np.maximum(cnt, 1)[:, None]
    dv = corr[:n]
    tri_corr = corr[n:]
    for k in range(3):
        dv[:, k] += np.bincount(tri.ravel(), np.repeat(tri_corr[:, k], 3), n)
    p += dv * (w > 0)[:, None]
    return np.any(dv != 0, axis=1) & (w > 0)


def push_out_of_capsule(p: np.ndarray, w: np.ndarray, cap: Capsule, margin: float) -> None:
    """Move free points out of a capsule (plus ``margin``), in place."""
    ab = cap.b - cap.a
    t = np.clip(((p - cap.a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    closest = cap.a + t[:, None] * ab
    d = p - closest
    dist = np.linalg.norm(d, axis=1)
    r = cap.radius + margin
    inside = (dist < r) & (w > 0)
    if inside.any():
        safe = np.maximum(dist[inside], 1e-9)[:, None]
        p[inside] = closest[inside] + d[inside] / safe * r


def step(
    model: ClothModel,
    x: np.ndarray,
    v: np.ndarray,
    *,
    dt: float = 1.0 / 60.0,
    substeps: int = 5,
    iterations: int = 2,
    pinned: np.ndarray | None = None,
    pinned_pos: np.ndarray | None = None,
    capsules: Sequence[Capsule] = (),
    projectors: Sequence[Callable[[np.ndarray, np.ndarray], None]] = (),
    tethers: Tethers | None = None,
    damping: float = 0.02,
    self_collision: bool = True,
    contact_friction: float = 0.0,
    friction: tuple[float, float] | None = None,
    contact_average: bool = False,
    prestabilize: bool = False,
) -> tuple[np.ndarray, np.ndarray]:
    """Advance the cloth one time step.

    Substeps beat iterations for the same cost (Macklin et al. 2019, "Small steps in physics
    simulation"): with 5 substeps of 2 sweeps a hanging garment's 99th-percentile edge strain is
    12 %, with 1 step of 10 sweeps 26 %. Cloth-cloth contacts are searched once per step and
    kept apart in every substep.

    Args:
        model: constraints and masses.
        x: (N, 3) positions.
        v: (N, 3) velocities.
        dt: time step, seconds.
        substeps: sub-steps of dt / substeps.
        iterations: Gauss-Seidel sweeps over all constraints per substep.
        pinned: indices held kinematically (hanger, grippers).
        pinned_pos: their positions at the end of the step, (len(pinned), 3); they move
            linearly from their current positions over the substeps.
        capsules: rigid colliders.
        projectors: extra constraints ``f(p, w)`` applied in place after every sweep.
        tethers: long-range attachments to the pinned vertices (see :class:`Tethers`).
        damping: fraction of velocity lost per step (air drag and internal friction).
        self_collision: whether to resolve cloth-cloth contact.
        contact_friction: share of its velocity a vertex in cloth-cloth contact loses per
            substep (a velocity damping of touching layers; 0 = none).
        friction: (static, kinetic) Coulomb friction between touching layers (see
            :func:`_self_collide`); None = frictionless contact, what the scenes use.
        contact_average: average each vertex's contact corrections (see
            :func:`_self_collide`); False is what the scenes use.
        prestabilize: push apart the layers that already overlap at the start of each substep
            in the start positions too (Macklin et al. 2014, "pre-stabilization"), so that
            removing an old overlap moves the cloth without giving it velocity; otherwise
            each substep's push of layers pressed together turns into outward velocity, and
            the cloth never comes to rest. False is what the scenes use.

    Returns:
        the new positions and velocities.
    """
    if substeps < 1 or iterations < 1:
        raise ValueError("substeps and iterations must be at least 1")
    has_pins = pinned is not None and len(pinned) > 0
    w = model.inv_mass.copy()
    if has_pins:
        w[pinned] = 0.0
        start = x[pinned].copy()
    free = (w > 0)[:, None]
    margin = 0.5 * model.thickness
    colours = []
    for i, j, rest, k in model.colours:
        wi, wj = w[i], w[j]
        ws = wi + wj
        inv_ws = np.where(ws > 0, 1.0 / np.where(ws > 0, ws, 1.0), 0.0)
        wcat = np.concatenate([wi, -wj])[:, None]
        colours.append((np.concatenate([i, j]), len(i), rest, k, wcat, inv_ws))
    h = dt / substeps
    keep = (1.0 - damping) ** (1.0 / substeps)
    ci = cj = None
    if self_collision:
        ci, cj = _contacts(model, x + v * dt)
    for sub in range(substeps):
        if prestabilize and ci is not None and len(ci):
            x = x.copy()
            _self_collide(model, x, w, ci, cj, average=contact_average)
        v = v * keep + GRAVITY * h * free
        p = x + v * h
        if has_pins:
            p[pinned] = start + (pinned_pos - start) * ((sub + 1) / substeps)
        for _ in range(iterations):
            _project_distance(p, colours)
        # Bending is soft and tethers only bite far from equilibrium: once per substep is enough.
        _project_jacobi(p, w, model.bending, model.n)
        if tethers is not None:
            _project_tethers(p, w, tethers)
        touched = None
        if ci is not None and len(ci):
            touched = _self_collide(
                model, p, w, ci, cj, x_prev=x, friction=friction, average=contact_average
            )
        if capsules:
            lo, hi = p.min(axis=0), p.max(axis=0)
        for cap in capsules:
            # A capsule whose box (grown by radius and margin) misses the cloth's box has
            # nothing to push: skipped, with the same result.
            reach = cap.radius + margin
            if np.all(np.minimum(cap.a, cap.b) - reach <= hi) and np.all(
                np.maximum(cap.a, cap.b) + reach >= lo
            ):
                push_out_of_capsule(p, w, cap, margin)
        for f in projectors:
            f(p, w)
        v = (p - x) / h
        if contact_friction > 0 and touched is not None:
            v[touched] *= 1.0 - contact_friction
        x = p
    return x, v


class Clip:
    """The hanger's clip as a projector (``step(..., projectors=(clip,))``) and its compiled
    twin (:meth:`compiled`, for :meth:`Kernel.step`).

    A seated vertex is held sideways by the clip and from below by the bar; it leaves the clip
    when lifted more than ``lip`` out of it, dragged more than ``pull`` sideways, or when a
    cloth edge at it is stretched by more than ``pull`` (pulled out of the clip's jaws).

    Args:
        model: the cloth.
        hang: (H,) clipped vertices.
        seats: (H, 3) their seats.
        lip: metres.
        pull: metres.
    """

    def __init__(
        self, model: ClothModel, hang: np.ndarray, seats: np.ndarray, lip: float, pull: float
    ) -> None:
        self.model = model
        self.hang = np.asarray(hang, dtype=np.int64)
        self.seats = np.asarray(seats, dtype=float).copy()
        self.lip, self.pull = float(lip), float(pull)
        self.seated = np.ones(len(self.hang), dtype=bool)
        hang_pos = np.full(model.n, -1)
        hang_pos[self.hang] = np.arange(len(self.hang))
        at_clip = np.nonzero((hang_pos[model.edges] >= 0).any(axis=1))[0]
        self.edges = model.edges[at_clip]
        self.rest = model.edge_rest[at_clip]
        self.owner = hang_pos[self.edges]  # -1 where an end is not clipped

    def __call__(self, p: np.ndarray, w: np.ndarray) -> None:
        idx = self.hang[self.seated]
        s = self.seats[self.seated]
        drag = np.linalg.norm(p[idx, :2] - s[:, :2], axis=1)
        rise = p[idx, 2] - s[:, 2]
        gone = (rise > self.lip) | (drag > self.pull)
        excess = np.linalg.norm(p[self.edges[:, 0]] - p[self.edges[:, 1]], axis=1) - self.rest
        pulled = np.zeros(len(self.hang) + 1, dtype=bool)
        hit = excess > self.pull
        pulled[self.owner[hit, 0]] = True  # -1 lands in the spare last slot
        pulled[self.owner[hit, 1]] = True
        gone |= pulled[:-1][self.seated]
        keep = ~gone
        p[idx[keep], :2] = s[keep, :2]
        p[idx[keep], 2] = np.maximum(p[idx[keep], 2], s[keep, 2])
        self.seated[np.nonzero(self.seated)[0][gone]] = False

    def compiled(self):
        """A ``graspsel._core.ClothClip`` with these seats, every vertex seated."""
        from graspsel import _core

        m = self.model
        return _core.ClothClip(
            self.hang, self.seats, np.ascontiguousarray(m.edges, dtype=np.int64),
            np.ascontiguousarray(m.edge_rest, dtype=float), self.lip, self.pull, m.n,
        )


class Kernel:
    """The trial's cloth step compiled (``graspsel._core.ClothKernel``, src/cloth.rs): the
    arithmetic of :func:`step` with ``contact_average=True`` and ``contact_friction=0`` (the
    trial's contact model), not bit for bit (sums run in another order), a few times faster.
    The scenes keep :func:`step`, so every dataset regenerates byte for byte.

    Args:
        model: the cloth.
    """

    def __init__(self, model: ClothModel) -> None:
        from graspsel import _core

        def i64(a):
            return np.ascontiguousarray(a, dtype=np.int64)

        def f64(a):
            return np.ascontiguousarray(a, dtype=float)

        def cons(c):
            i, j, rest, k = c
            return i64(i), i64(j), f64(rest), f64(k)

        self.model = model
        self._k = _core.ClothKernel(
            i64(model.triangles), f64(model.inv_mass), [cons(c) for c in model.colours],
            cons(model.bending), i64(model.exclude), float(model.thickness),
        )

    @classmethod
    def of(cls, model: ClothModel) -> Kernel:
        """The model's kernel, built once."""
        if model._kernel is None:
            model._kernel = cls(model)
        return model._kernel

    def contacts(self, x: np.ndarray, radius: float) -> np.ndarray:
        """(K, 2) candidate pairs of collision points of ``x`` within ``radius``."""
        return self._k.contacts(np.ascontiguousarray(x, dtype=float), float(radius))

    def step(
        self,
        x: np.ndarray,
        v: np.ndarray,
        *,
        dt: float = 1.0 / 60.0,
        substeps: int = 5,
        iterations: int = 2,
        pinned: np.ndarray | None = None,
        pinned_pos: np.ndarray | None = None,
        capsules: Sequence[Capsule] = (),
        tethers: Tethers | None = None,
        clip=None,
        damping: float = 0.02,
        friction: tuple[float, float] | None = None,
        prestabilize: bool = False,
        detect_every_substep: bool = False,
        mass_weighted_contacts: bool = False,
        self_collision: bool = True,
        conserve_momentum: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance the cloth one time step; the arguments are :func:`step`'s, and ``clip`` a
        :meth:`Clip.compiled` (its ``seated`` changes in place).

        Args:
            detect_every_substep: search cloth-cloth contacts at the start of every substep
                (on the positions it predicts) instead of once per step.
            mass_weighted_contacts: split each contact's correction between its two points by
                their inverse masses (0 for cloth held in the jaws), as every other constraint
                is, instead of half and half.
            self_collision: whether to resolve cloth-cloth contact.
            conserve_momentum: project each contact on the vertices it involves (a centroid's
                share spread over its three vertices by barycentric weight and inverse mass)
                and relax it per contact, so that the contact pass conserves momentum (see
                docs/synth.md, "Scoring at rest"); off, the averaged pushes of :func:`step`.
        """
        if tethers is not None and tethers.table is None:
            raise ValueError("tethers: the kernel needs the table form (make_tethers)")
        pins = np.zeros(0, dtype=np.int64) if pinned is None else np.asarray(pinned, np.int64)
        pos = np.zeros((len(pins), 3)) if pinned_pos is None else pinned_pos
        caps = np.array([[*c.a, *c.b, c.radius] for c in capsules], dtype=float).reshape(-1, 7)
        return self._k.step(
            np.ascontiguousarray(x, dtype=float), np.ascontiguousarray(v, dtype=float),
            pinned=pins, pinned_pos=np.ascontiguousarray(pos, dtype=float), capsules=caps,
            tether_anchors=None if tethers is None else tethers.anchors,
            tether_table=None if tethers is None else tethers.table,
            clip=clip, dt=dt, substeps=substeps, iterations=iterations, damping=damping,
            friction=friction, prestabilize=prestabilize,
            detect_every_substep=detect_every_substep,
            mass_weighted_contacts=mass_weighted_contacts, self_collision=self_collision,
            conserve_momentum=conserve_momentum,
        )
