"""Tests of the trial's compiled cloth step (graspsel._core.ClothKernel, src/cloth.rs) against
the NumPy step it replaces in the trial, on tiny cloths."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from graspsel.synth import cloth

THICKNESS = 0.01


def _sheets(rows: int = 5, cols: int = 5, spacing: float = 0.04):
    """Two square sheets of rows x cols vertices, apart in their rest state (so nothing is
    excluded from contact between them), as the garment fields build_model reads."""
    gy, gx = np.mgrid[0:rows, 0:cols]
    flat = np.stack([gx.ravel() * spacing, -gy.ravel() * spacing], 1).astype(float)
    tri = []
    for r in range(rows - 1):
        for c in range(cols - 1):
            a = r * cols + c
            tri += [(a, a + 1, a + cols + 1), (a, a + cols + 1, a + cols)]
    tri = np.array(tri)
    n1 = rows * cols
    pattern = np.concatenate([flat, flat + np.array([1.0, 0.0])])
    triangles = np.concatenate([tri, tri + n1])
    rest = np.concatenate([pattern, np.zeros((2 * n1, 1))], 1)
    return SimpleNamespace(
        triangles=triangles,
        n_vertices=2 * n1,
        pattern=pattern,
        rest=rest,
        tri_part=np.zeros(len(triangles), dtype=np.int64),
        vertex_part=np.zeros(2 * n1, dtype=np.int64),
        collar_grid=None,
    ), n1


@pytest.fixture(scope="module")
def setup():
    g, n1 = _sheets()
    model = cloth.build_model(g, bend=0.05, thickness=THICKNESS)
    rng = np.random.default_rng(3)
    # The second sheet hangs 7 mm in front of the first, shifted a little: the layers overlap
    # (closer than the thickness) and slide over each other.
    x = np.concatenate([g.rest[:n1], g.rest[:n1] + np.array([0.011, 0.007, 0.006])])
    x = x[:, [0, 2, 1]]  # vertical sheets in the x-z plane, normal along y
    x += rng.normal(0, 0.001, x.shape)
    v = rng.normal(0, 0.05, x.shape)
    return g, n1, model, x, v


def _numpy_and_kernel(model, x, v, **kw):
    clip_args = kw.pop("clip", None)
    np_kw, k_kw = dict(kw), dict(kw)
    clips = None
    if clip_args is not None:
        numpy_clip = cloth.Clip(model, *clip_args)
        compiled = cloth.Clip(model, *clip_args).compiled()
        np_kw["projectors"] = (numpy_clip,)
        k_kw["clip"] = compiled
        clips = (numpy_clip, compiled)
    a = cloth.step(model, x.copy(), v.copy(), contact_average=True, **np_kw)
    b = cloth.Kernel(model).step(x.copy(), v.copy(), **k_kw)
    return a, b, clips


def test_contact_candidates_match_the_kd_tree(setup):
    _, _, model, x, v = setup
    pred = x + v / 60.0
    i, j = cloth._contacts(model, pred)
    assert len(i) > 20  # the layers do touch
    got = cloth.Kernel(model).contacts(pred, 1.5 * model.thickness)
    assert sorted(map(tuple, got.tolist())) == sorted(zip(i.tolist(), j.tolist()))


@pytest.mark.parametrize("friction", [None, (0.5, 0.4)])
@pytest.mark.parametrize("prestabilize", [False, True])
def test_one_step_matches_numpy(setup, friction, prestabilize):
    _, _, model, x, v = setup
    pins = np.array([0, 4])
    caps = [cloth.Capsule(np.array([0.05, -0.05, -0.06]), np.array([0.05, 0.05, -0.06]), 0.01)]
    tethers = cloth.make_tethers(model, pins)
    a, b, _ = _numpy_and_kernel(
        model, x, v, pinned=pins, pinned_pos=x[pins] + [0.0, 0.0, 0.01], capsules=caps,
        tethers=tethers, friction=friction, prestabilize=prestabilize, damping=0.05,
    )
    # The same arithmetic in another summation order: equal to rounding (velocities are
    # displacements over a 1/300 s substep, hence the looser bound).
    assert np.abs(a[0] - b[0]).max() < 1e-12
    assert np.abs(a[1] - b[1]).max() < 1e-9
    assert np.abs(a[0] - x).max() > 1e-3  # and the step did something


def test_clip_matches_numpy_and_lets_go(setup):
    _, n1, model, x, v = setup
    hang = np.arange(n1, n1 + 5)  # the second sheet's top row
    seats = x[hang].copy()
    seats[0, 2] -= 0.03  # this vertex sits 3 cm above its seat: it leaves the clip
    (a, b, (np_clip, k_clip)) = _numpy_and_kernel(
        model, x, v, clip=(hang, seats, 0.015, 0.02), friction=(0.5, 0.4), prestabilize=True
    )
    assert np.abs(a[0] - b[0]).max() < 1e-12
    assert np.abs(a[1] - b[1]).max() < 1e-9
    assert np_clip.seated.tolist() == k_clip.seated.tolist()
    assert not k_clip.seated[0] and k_clip.seated[1:].all()
    # Seated vertices stay on their seats sideways.
    assert np.allclose(b[0][hang[1:], :2], seats[1:, :2])


def test_bad_input_names_the_argument(setup):
    _, _, model, x, v = setup
    k = cloth.Kernel(model)
    with pytest.raises(ValueError, match="x"):
        k.step(x[:-1], v)
    with pytest.raises(ValueError, match="pinned"):
        k.step(x, v, pinned=np.array([len(x)]), pinned_pos=np.zeros((1, 3)))


def test_contacts_searched_every_substep_agree_on_slow_cloth(setup):
    # Candidates reach half a thickness past contact, so for cloth moving under a millimetre a
    # step, searching them once per step or in every substep finds the same touching pairs.
    _, _, model, x, v = setup
    k = cloth.Kernel(model)
    slow = v * 0.01
    a = k.step(x, slow, friction=(0.5, 0.4), prestabilize=True)
    b = k.step(x, slow, friction=(0.5, 0.4), prestabilize=True, detect_every_substep=True)
    assert np.abs(a[0] - b[0]).max() < 1e-12
    c = k.step(x, slow, friction=(0.5, 0.4), prestabilize=True, self_collision=False)
    assert np.abs(a[0] - c[0]).max() > 1e-4  # the layers do push each other


@pytest.mark.parametrize("friction", [None, (0.5, 0.4)])
def test_the_conserving_contact_pass_keeps_momentum(friction):
    # Two overlapping free sheets with no bending (its averaged Jacobi pass is not
    # momentum-conserving), no pins, no damping: stretch constraints and a momentum-conserving
    # contact pass leave the total momentum at what gravity gave it. The averaged pushes
    # (conserve_momentum off, sessions 3-4) do not, which is why the trial does not use them.
    g, n1 = _sheets()
    model = cloth.build_model(g, bend=0.0, thickness=THICKNESS)
    rng = np.random.default_rng(3)
    x = np.concatenate([g.rest[:n1], g.rest[:n1] + np.array([0.011, 0.007, 0.006])])[:, [0, 2, 1]]
    x += rng.normal(0, 0.001, x.shape)
    v = rng.normal(0, 0.05, x.shape)
    m = 1.0 / model.inv_mass
    gravity = np.array([0.0, 0.0, -9.81 / 60]) * m.sum()
    k = cloth.Kernel(model)

    def momentum_error(conserve):
        xa, va = k.step(x, v, damping=0.0, friction=friction, prestabilize=True,
                        conserve_momentum=conserve)
        return np.abs((m[:, None] * (va - v)).sum(0) - gravity).max(), xa

    err, xa = momentum_error(True)
    assert err < 1e-12 * np.abs(gravity).max()
    err_averaged, _ = momentum_error(False)
    assert err_averaged > 1e-3 * np.abs(gravity).max()
    # And the layers were pushed apart: fewer touching pairs than without contact.
    q = cloth.collision_points(xa, model.triangles)
    i, j = cloth._contacts(model, xa)
    touching = (np.linalg.norm(q[i] - q[j], axis=1) < THICKNESS).sum()
    xn, _ = k.step(x, v, damping=0.0, self_collision=False)
    qn = cloth.collision_points(xn, model.triangles)
    i, j = cloth._contacts(model, xn)
    assert touching < (np.linalg.norm(qn[i] - qn[j], axis=1) < THICKNESS).sum()
