//! The simulated trial's cloth step, compiled: the same position-based dynamics as
//! `graspsel.synth.cloth.step` with the trial's contact model (Coulomb friction, averaged
//! contact pushes, pre-stabilisation), tethers, capsules and the hanger's clip.
//!
//! Pure Rust, no Python: `src/python/cloth.rs` is the binding. The synthetic scenes keep the
//! NumPy solver (their datasets are hash-checked), so nothing here has to be bit-identical to
//! it; `tests/test_cloth_kernel.py` checks one step against the NumPy path within float
//! tolerance.

use std::collections::HashMap;

/// A point in space, metres.
pub type Vec3 = [f64; 3];

const GRAVITY_Z: f64 = -9.81;

#[inline]
fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

#[inline]
fn add(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

#[inline]
fn scale(a: Vec3, s: f64) -> Vec3 {
    [a[0] * s, a[1] * s, a[2] * s]
}

#[inline]
fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

#[inline]
fn norm(a: Vec3) -> f64 {
    dot(a, a).sqrt()
}

/// Distance constraints `(i, j, rest, stiffness per projection)`.
#[derive(Clone, Debug, Default)]
pub struct Constraints {
    pub i: Vec<usize>,
    pub j: Vec<usize>,
    pub rest: Vec<f64>,
    pub k: Vec<f64>,
}

impl Constraints {
    pub fn len(&self) -> usize {
        self.i.len()
    }

    pub fn is_empty(&self) -> bool {
        self.i.is_empty()
    }
}

/// What does not change while the cloth moves (`graspsel.synth.cloth.ClothModel`).
#[derive(Clone, Debug)]
pub struct Model {
    pub triangles: Vec<[usize; 3]>,
    pub inv_mass: Vec<f64>,
    /// Stretch (and stiff collar) constraints by colour, solved Gauss-Seidel.
    pub colours: Vec<Constraints>,
    /// Soft bending constraints, projected Jacobi-style once per substep.
    pub bending: Constraints,
    /// Sorted codes `a * P + b` (a < b) of collision-point pairs that touch at rest.
    pub exclude: Vec<u64>,
    /// Self-collision distance between collision points, metres.
    pub thickness: f64,
    /// Per vertex, the triangles it belongs to (its centroids' collision points).
    vertex_triangles: Vec<Vec<usize>>,
}

/// A rigid segment with a radius (hanger bar, fingers).
#[derive(Clone, Copy, Debug)]
pub struct Capsule {
    pub a: Vec3,
    pub b: Vec3,
    pub radius: f64,
}

/// Long-range attachments as an (anchors x vertices) table of geodesic lengths (infinite
/// where there is none).
#[derive(Clone, Debug)]
pub struct Tethers {
    pub anchors: Vec<usize>,
    pub table: Vec<f64>,
}

/// The hanger's clip (`graspsel.sim.trial`'s projector): a seated vertex is held sideways by
/// the clip and from below by the bar, and leaves the clip when lifted `lip` out of it, dragged
/// more than `pull` sideways, or when a cloth edge at it is stretched by more than `pull`.
#[derive(Clone, Debug)]
pub struct Clip {
    pub hang: Vec<usize>,
    pub seats: Vec<Vec3>,
    pub seated: Vec<bool>,
    /// Edges with an end in the clip, their rest lengths and the clip positions (index into
    /// `hang`) of their ends, if clipped.
    pub edges: Vec<[usize; 2]>,
    pub edge_rest: Vec<f64>,
    pub edge_owner: Vec<[Option<usize>; 2]>,
    pub lip: f64,
    pub pull: f64,
}

impl Clip {
    /// A clip over `hang` (vertices seated at `seats`) with the cloth edges `edges`.
    pub fn new(
        hang: Vec<usize>,
        seats: Vec<Vec3>,
        seated: Vec<bool>,
        edges: &[[usize; 2]],
        edge_rest: &[f64],
        lip: f64,
        pull: f64,
    ) -> Self {
        let mut pos: HashMap<usize, usize> = HashMap::new();
        for (k, &h) in hang.iter().enumerate() {
            pos.insert(h, k);
        }
        let mut out_edges = Vec::new();
        let mut out_rest = Vec::new();
        let mut owner = Vec::new();
        for (e, &r) in edges.iter().zip(edge_rest) {
            let o = [pos.get(&e[0]).copied(), pos.get(&e[1]).copied()];
            if o[0].is_some() || o[1].is_some() {
                out_edges.push(*e);
                out_rest.push(r);
                owner.push(o);
            }
        }
        Clip {
            hang,
            seats,
            seated,
            edges: out_edges,
            edge_rest: out_rest,
            edge_owner: owner,
            lip,
            pull,
        }
    }

    fn project(&mut self, p: &mut [Vec3]) {
        let mut gone = vec![false; self.hang.len()];
        for (k, &h) in self.hang.iter().enumerate() {
            if !self.seated[k] {
                continue;
            }
            let s = self.seats[k];
            let drag = ((p[h][0] - s[0]).powi(2) + (p[h][1] - s[1]).powi(2)).sqrt();
            let rise = p[h][2] - s[2];
            gone[k] = rise > self.lip || drag > self.pull;
        }
        for (e, (&r, o)) in self
            .edges
            .iter()
            .zip(self.edge_rest.iter().zip(&self.edge_owner))
        {
            if norm(sub(p[e[0]], p[e[1]])) - r > self.pull {
                // Both ends leave the clip, where they are clipped.
                if let Some(a) = o[0] {
                    gone[a] = true;
                }
                if let Some(b) = o[1] {
                    gone[b] = true;
                }
            }
        }
        for (k, &h) in self.hang.iter().enumerate() {
            if !self.seated[k] {
                continue;
            }
            if gone[k] {
                self.seated[k] = false;
            } else {
                let s = self.seats[k];
                p[h][0] = s[0];
                p[h][1] = s[1];
                p[h][2] = p[h][2].max(s[2]);
            }
        }
    }
}

/// The step's settings (`graspsel.synth.cloth.step`'s keywords the trial uses).
#[derive(Clone, Copy, Debug)]
pub struct StepOptions {
    pub dt: f64,
    pub substeps: usize,
    pub iterations: usize,
    /// Fraction of velocity lost per step.
    pub damping: f64,
    /// (static, kinetic) Coulomb coefficients between touching layers; None = frictionless.
    pub friction: Option<(f64, f64)>,
    pub prestabilize: bool,
    /// Search cloth-cloth contacts in every substep instead of once per step.
    pub detect_every_substep: bool,
    /// Split each contact's correction between its two points by their inverse masses (as
    /// every other PBD constraint is) instead of half and half (see `Model::self_collide`).
    pub mass_weighted_contacts: bool,
    /// Resolve cloth-cloth contact at all.
    pub self_collision: bool,
    /// Project each contact as a constraint on the vertices it involves (a triangle
    /// centroid's correction spread over its three vertices by their barycentric weight and
    /// inverse mass), relaxed per contact, so that the contact pass moves no momentum
    /// between free cloth and nowhere (see `Model::self_collide_conserving`). Off: the
    /// averaged pushes of `graspsel.synth.cloth.step`.
    pub conserve_momentum: bool,
}

impl Default for StepOptions {
    fn default() -> Self {
        StepOptions {
            dt: 1.0 / 60.0,
            substeps: 5,
            iterations: 2,
            damping: 0.02,
            friction: None,
            prestabilize: false,
            detect_every_substep: false,
            mass_weighted_contacts: false,
            self_collision: true,
            conserve_momentum: false,
        }
    }
}

impl Model {
    /// A model from the NumPy model's arrays. Fails with a message when an index is out of
    /// range or the arrays disagree in length.
    pub fn new(
        triangles: Vec<[usize; 3]>,
        inv_mass: Vec<f64>,
        colours: Vec<Constraints>,
        bending: Constraints,
        mut exclude: Vec<u64>,
        thickness: f64,
    ) -> Result<Self, String> {
        let n = inv_mass.len();
        if triangles.iter().flatten().any(|&v| v >= n) {
            return Err(format!("triangles: a vertex index is not below {n}"));
        }
        for (name, c) in colours
            .iter()
            .map(|c| ("colours", c))
            .chain(std::iter::once(("bending", &bending)))
        {
            let m = c.i.len();
            if c.j.len() != m || c.rest.len() != m || c.k.len() != m {
                return Err(format!("{name}: i, j, rest and k differ in length"));
            }
            if c.i.iter().chain(&c.j).any(|&v| v >= n) {
                return Err(format!("{name}: a vertex index is not below {n}"));
            }
        }
        if thickness.is_nan() || thickness <= 0.0 {
            return Err(format!("thickness: must be positive, got {thickness}"));
        }
        exclude.sort_unstable();
        let mut vertex_triangles = vec![Vec::new(); n];
        for (t, tri) in triangles.iter().enumerate() {
            for &v in tri {
                vertex_triangles[v].push(t);
            }
        }
        Ok(Model {
            triangles,
            inv_mass,
            colours,
            bending,
            exclude,
            thickness,
            vertex_triangles,
        })
    }

    pub fn n(&self) -> usize {
        self.inv_mass.len()
    }

    /// Vertices, then triangle centroids: the points self-collision keeps apart.
    pub fn collision_points(&self, x: &[Vec3], out: &mut Vec<Vec3>) {
        out.clear();
        out.extend_from_slice(x);
        for t in &self.triangles {
            let c = add(add(x[t[0]], x[t[1]]), x[t[2]]);
            out.push(scale(c, 1.0 / 3.0));
        }
    }

    fn excluded(&self, code: u64) -> bool {
        self.exclude.binary_search(&code).is_ok()
    }

    /// Pairs (a < b) of collision points of `x` closer than `radius` (at most), minus the
    /// pairs that touch at rest.
    pub fn contacts(&self, x: &[Vec3], radius: f64) -> Vec<(usize, usize)> {
        let mut q = Vec::new();
        self.collision_points(x, &mut q);
        let n_q = q.len() as u64;
        let mut pairs = close_pairs(&q, radius);
        pairs.retain(|&(a, b)| !self.excluded(a as u64 * n_q + b as u64));
        pairs
    }

    /// One time step; `x` and `v` are advanced in place.
    #[allow(clippy::too_many_arguments)]
    pub fn step(
        &self,
        x: &mut Vec<Vec3>,
        v: &mut [Vec3],
        pinned: &[usize],
        pinned_pos: &[Vec3],
        capsules: &[Capsule],
        tethers: Option<&Tethers>,
        mut clip: Option<&mut Clip>,
        opts: &StepOptions,
    ) {
        let n = self.n();
        let mut w = self.inv_mass.clone();
        for &k in pinned {
            w[k] = 0.0;
        }
        let start: Vec<Vec3> = pinned.iter().map(|&k| x[k]).collect();
        let substeps = opts.substeps.max(1);
        let h = opts.dt / substeps as f64;
        let keep = (1.0 - opts.damping).powf(1.0 / substeps as f64);
        let margin = 0.5 * self.thickness;
        let search = 1.5 * self.thickness;
        let mut pairs = if opts.detect_every_substep || !opts.self_collision {
            Vec::new()
        } else {
            let pred: Vec<Vec3> = x
                .iter()
                .zip(v.iter())
                .map(|(a, b)| add(*a, scale(*b, opts.dt)))
                .collect();
            self.contacts(&pred, search)
        };
        let mut scratch = Scratch::default();
        let mut p = vec![[0.0; 3]; n];
        for s in 0..substeps {
            if opts.detect_every_substep && opts.self_collision {
                let pred: Vec<Vec3> = x
                    .iter()
                    .zip(v.iter())
                    .map(|(a, b)| add(*a, scale(scale(*b, keep), h)))
                    .collect();
                pairs = self.contacts(&pred, search);
            }
            if opts.prestabilize && !pairs.is_empty() {
                if opts.conserve_momentum {
                    self.self_collide_conserving(x, &w, &pairs, None, None, &mut scratch);
                } else {
                    self.self_collide(
                        x,
                        &w,
                        &pairs,
                        None,
                        None,
                        opts.mass_weighted_contacts,
                        &mut scratch,
                    );
                }
            }
            for k in 0..n {
                let free = if w[k] > 0.0 { 1.0 } else { 0.0 };
                v[k] = scale(v[k], keep);
                v[k][2] += GRAVITY_Z * h * free;
                p[k] = add(x[k], scale(v[k], h));
            }
            let f = (s + 1) as f64 / substeps as f64;
            for (m, &k) in pinned.iter().enumerate() {
                p[k] = add(start[m], scale(sub(pinned_pos[m], start[m]), f));
            }
            for _ in 0..opts.iterations {
                self.project_distance(&mut p, &w);
            }
            self.project_bending(&mut p, &w, &mut scratch);
            if let Some(t) = tethers {
                project_tethers(&mut p, &w, t, &mut scratch);
            }
            if !pairs.is_empty() {
                if opts.conserve_momentum {
                    self.self_collide_conserving(
                        &mut p,
                        &w,
                        &pairs,
                        Some(x.as_slice()),
                        opts.friction,
                        &mut scratch,
                    );
                } else {
                    self.self_collide(
                        &mut p,
                        &w,
                        &pairs,
                        Some(x.as_slice()),
                        opts.friction,
                        opts.mass_weighted_contacts,
                        &mut scratch,
                    );
                }
            }
            if !capsules.is_empty() {
                let (lo, hi) = bounds(&p);
                for cap in capsules {
                    let reach = cap.radius + margin;
                    let hits = (0..3).all(|a| {
                        cap.a[a].min(cap.b[a]) - reach <= hi[a]
                            && cap.a[a].max(cap.b[a]) + reach >= lo[a]
                    });
                    if hits {
                        push_out_of_capsule(&mut p, &w, cap, margin);
                    }
                }
            }
            if let Some(c) = clip.as_deref_mut() {
                c.project(&mut p);
            }
            for k in 0..n {
                v[k] = scale(sub(p[k], x[k]), 1.0 / h);
            }
            std::mem::swap(x, &mut p);
        }
    }

    /// One Gauss-Seidel sweep over the coloured distance constraints.
    fn project_distance(&self, p: &mut [Vec3], w: &[f64]) {
        for c in &self.colours {
            for m in 0..c.len() {
                let (i, j) = (c.i[m], c.j[m]);
                let (wi, wj) = (w[i], w[j]);
                let ws = wi + wj;
                if ws <= 0.0 {
                    continue;
                }
                let d = sub(p[j], p[i]);
                let length = norm(d);
                let s = c.k[m] * (length - c.rest[m]) * (1.0 / ws) / length.max(1e-9);
                let d = scale(d, s);
                p[i] = add(p[i], scale(d, wi));
                p[j] = sub(p[j], scale(d, wj));
            }
        }
    }

    /// One averaged Jacobi pass over the bending constraints.
    fn project_bending(&self, p: &mut [Vec3], w: &[f64], sc: &mut Scratch) {
        let b = &self.bending;
        if b.is_empty() {
            return;
        }
        let n = p.len();
        sc.corr.clear();
        sc.corr.resize(n, [0.0; 3]);
        sc.count.clear();
        sc.count.resize(n, 0);
        for m in 0..b.len() {
            let (i, j) = (b.i[m], b.j[m]);
            let d = sub(p[j], p[i]);
            let length = norm(d);
            let (wi, wj) = (w[i], w[j]);
            let s = b.k[m] * (length - b.rest[m]) / (length * (wi + wj)).max(1e-12);
            let c = scale(d, s);
            sc.corr[i] = add(sc.corr[i], scale(c, wi));
            sc.corr[j] = sub(sc.corr[j], scale(c, wj));
            sc.count[i] += 1;
            sc.count[j] += 1;
        }
        for ((q, c), &k) in p.iter_mut().zip(&sc.corr).zip(&sc.count) {
            if k > 0 {
                *q = add(*q, scale(*c, 1.0 / k as f64));
            }
        }
    }

    /// Pushes apart the pairs closer than the thickness, averaged per vertex over the
    /// collision points it stands for, with position-based Coulomb friction when `x_prev`
    /// (the substep's start) and `friction` are given.
    ///
    /// With `mass_weighted`, each point takes the share w / (w_i + w_j) of the correction
    /// (its inverse mass: the vertex's, or the mean of a centroid's three vertices'), as every
    /// other PBD constraint does; otherwise half. Half and half leaves a free layer pressed
    /// against cloth held in the jaws (inverse mass 0) with half its overlap and half its
    /// friction after every pass.
    #[allow(clippy::too_many_arguments)]
    fn self_collide(
        &self,
        p: &mut [Vec3],
        w: &[f64],
        pairs: &[(usize, usize)],
        x_prev: Option<&[Vec3]>,
        friction: Option<(f64, f64)>,
        mass_weighted: bool,
        sc: &mut Scratch,
    ) {
        let n = p.len();
        self.collision_points(p, &mut sc.q);
        if mass_weighted {
            sc.mobility.clear();
            sc.mobility.extend_from_slice(w);
            for tri in &self.triangles {
                sc.mobility.push((w[tri[0]] + w[tri[1]] + w[tri[2]]) / 3.0);
            }
        }
        let n_q = sc.q.len();
        let friction = self.friction_reference(x_prev, friction, &mut sc.q0);
        sc.qcorr.clear();
        sc.qcorr.resize(n_q, [0.0; 3]);
        sc.count.clear();
        sc.count.resize(n_q, 0);
        let t = self.thickness;
        let mut any = false;
        for &(i, j) in pairs {
            let d = sub(sc.q[j], sc.q[i]);
            let dist = norm(d);
            if dist >= t {
                continue;
            }
            any = true;
            let normal = scale(d, 1.0 / dist.max(1e-9));
            let depth = t - dist;
            let (share_i, share_j) = if mass_weighted {
                let (wi, wj) = (sc.mobility[i], sc.mobility[j]);
                if wi + wj <= 0.0 {
                    continue;
                }
                (wi / (wi + wj), wj / (wi + wj))
            } else {
                (0.5, 0.5)
            };
            let push = contact_push(&sc.q, &sc.q0, (i, j), normal, depth, friction);
            sc.qcorr[j] = add(sc.qcorr[j], scale(push, share_j));
            sc.qcorr[i] = sub(sc.qcorr[i], scale(push, share_i));
            if share_i > 0.0 {
                sc.count[i] += 1;
            }
            if share_j > 0.0 {
                sc.count[j] += 1;
            }
        }
        if !any {
            return;
        }
        for k in 0..n_q {
            if sc.count[k] > 1 {
                sc.qcorr[k] = scale(sc.qcorr[k], 1.0 / sc.count[k] as f64);
            }
        }
        for k in 0..n {
            if w[k] <= 0.0 {
                continue;
            }
            let mut times = (sc.count[k] > 0) as usize;
            let mut dv = sc.qcorr[k];
            for &tri in &self.vertex_triangles[k] {
                let c = n + tri;
                if sc.count[c] > 0 {
                    times += 1;
                    dv = add(dv, sc.qcorr[c]);
                }
            }
            if times > 0 {
                p[k] = add(p[k], scale(dv, 1.0 / times as f64));
            }
        }
    }

    /// The vertices a collision point stands for and their barycentric weights: a vertex
    /// itself, or a triangle centroid's three vertices at a third each.
    fn point_vertices(&self, k: usize) -> ([usize; 3], [f64; 3], usize) {
        let n = self.n();
        if k < n {
            ([k, 0, 0], [1.0, 0.0, 0.0], 1)
        } else {
            (self.triangles[k - n], [1.0 / 3.0; 3], 3)
        }
    }

    /// The friction both contact passes apply: `friction` when the substep's start `x_prev`
    /// is known too (its collision points then go to `q0`, what sliding is measured from),
    /// else none.
    fn friction_reference(
        &self,
        x_prev: Option<&[Vec3]>,
        friction: Option<(f64, f64)>,
        q0: &mut Vec<Vec3>,
    ) -> Option<(f64, f64)> {
        let x0 = x_prev?;
        let friction = friction?;
        self.collision_points(x0, q0);
        Some(friction)
    }

    /// Pushes apart the pairs closer than the thickness (with position-based Coulomb friction
    /// when `x_prev` and `friction` are given, as in `self_collide`), each pair projected as a
    /// constraint on the vertices it involves: vertex v of either point moves by
    /// `w_v b_v / W` of the pair's correction, with b_v its barycentric weight in the point
    /// and `W = sum w b^2` over both points' vertices, so that a pair moves no momentum
    /// (sum of m_v dx_v is zero; a held vertex, w = 0, takes none and its partner all). A
    /// vertex in several touching pairs would overshoot (Jacobi); every pair's correction is
    /// scaled by one over the largest number of touching pairs among its vertices, which
    /// keeps each pair's correction balanced. `self_collide` averages per point and per
    /// vertex instead, and moves a centroid's push onto each of its three vertices whole:
    /// the two sides of a pair are then divided by different counts, and the pass shifts
    /// free cloth by up to several times what gravity does in a substep.
    fn self_collide_conserving(
        &self,
        p: &mut [Vec3],
        w: &[f64],
        pairs: &[(usize, usize)],
        x_prev: Option<&[Vec3]>,
        friction: Option<(f64, f64)>,
        sc: &mut Scratch,
    ) {
        let n = p.len();
        self.collision_points(p, &mut sc.q);
        let friction = self.friction_reference(x_prev, friction, &mut sc.q0);
        let t = self.thickness;
        // First pass: the touching pairs, their corrections and each vertex's count.
        sc.count.clear();
        sc.count.resize(n, 0);
        sc.touching.clear();
        for &(i, j) in pairs {
            let d = sub(sc.q[j], sc.q[i]);
            let dist = norm(d);
            if dist >= t {
                continue;
            }
            let normal = scale(d, 1.0 / dist.max(1e-9));
            let depth = t - dist;
            let push = contact_push(&sc.q, &sc.q0, (i, j), normal, depth, friction);
            let (vi, bi, ni) = self.point_vertices(i);
            let (vj, bj, nj) = self.point_vertices(j);
            let big_w: f64 = vi[..ni]
                .iter()
                .zip(&bi[..ni])
                .chain(vj[..nj].iter().zip(&bj[..nj]))
                .map(|(&v, &b)| w[v] * b * b)
                .sum();
            if big_w <= 0.0 {
                continue;
            }
            for &v in vi[..ni].iter().chain(&vj[..nj]) {
                sc.count[v] += 1;
            }
            sc.touching.push((i, j, scale(push, 1.0 / big_w)));
        }
        if sc.touching.is_empty() {
            return;
        }
        sc.corr.clear();
        sc.corr.resize(n, [0.0; 3]);
        for &(i, j, push) in &sc.touching {
            let (vi, bi, ni) = self.point_vertices(i);
            let (vj, bj, nj) = self.point_vertices(j);
            let most = vi[..ni]
                .iter()
                .chain(&vj[..nj])
                .map(|&v| sc.count[v])
                .max()
                .unwrap_or(1)
                .max(1);
            let push = scale(push, 1.0 / most as f64);
            for (&v, &b) in vi[..ni].iter().zip(&bi[..ni]) {
                sc.corr[v] = sub(sc.corr[v], scale(push, w[v] * b));
            }
            for (&v, &b) in vj[..nj].iter().zip(&bj[..nj]) {
                sc.corr[v] = add(sc.corr[v], scale(push, w[v] * b));
            }
        }
        for (q, c) in p.iter_mut().zip(&sc.corr) {
            *q = add(*q, *c);
        }
    }
}

#[derive(Default)]
struct Scratch {
    mobility: Vec<f64>,
    q: Vec<Vec3>,
    q0: Vec<Vec3>,
    qcorr: Vec<Vec3>,
    corr: Vec<Vec3>,
    count: Vec<usize>,
    /// Touching pairs and their corrections over W (`self_collide_conserving`).
    touching: Vec<(usize, usize, Vec3)>,
}

/// The correction that separates contact `(i, j)` (points `q`, unit `normal` from i to j,
/// overlap `depth`), less the sliding that Coulomb friction holds back: the relative tangential
/// motion since `q0` is undone whole while it is within `mu_s * depth` (static), else by at
/// most `mu_k * depth` (kinetic). Both contact passes share it, so their friction is one law.
fn contact_push(
    q: &[Vec3],
    q0: &[Vec3],
    (i, j): (usize, usize),
    normal: Vec3,
    depth: f64,
    friction: Option<(f64, f64)>,
) -> Vec3 {
    let push = scale(normal, depth);
    let Some((mu_s, mu_k)) = friction else {
        return push;
    };
    let rel = sub(sub(q[j], q0[j]), sub(q[i], q0[i]));
    let tang = sub(rel, scale(normal, dot(rel, normal)));
    let slide = norm(tang);
    let keep = if slide <= mu_s * depth {
        1.0
    } else {
        (mu_k * depth / slide.max(1e-12)).min(1.0)
    };
    sub(push, scale(tang, keep))
}

fn bounds(p: &[Vec3]) -> (Vec3, Vec3) {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for q in p {
        for a in 0..3 {
            lo[a] = lo[a].min(q[a]);
            hi[a] = hi[a].max(q[a]);
        }
    }
    (lo, hi)
}

/// Moves free points out of a capsule grown by `margin`, in place.
pub fn push_out_of_capsule(p: &mut [Vec3], w: &[f64], cap: &Capsule, margin: f64) {
    let ab = sub(cap.b, cap.a);
    let ab2 = dot(ab, ab).max(1e-12);
    let r = cap.radius + margin;
    for (q, &wk) in p.iter_mut().zip(w) {
        if wk <= 0.0 {
            continue;
        }
        let t = (dot(sub(*q, cap.a), ab) / ab2).clamp(0.0, 1.0);
        let closest = add(cap.a, scale(ab, t));
        let d = sub(*q, closest);
        let dist = norm(d);
        if dist < r {
            *q = add(closest, scale(d, r / dist.max(1e-9)));
        }
    }
}

/// Tethers: a vertex farther from an anchor than its table length moves to the mean of its
/// targets on those anchors' spheres.
fn project_tethers(p: &mut [Vec3], w: &[f64], t: &Tethers, sc: &mut Scratch) {
    let n = p.len();
    sc.corr.clear();
    sc.corr.resize(n, [0.0; 3]);
    sc.count.clear();
    sc.count.resize(n, 0);
    for (a, &anchor) in t.anchors.iter().enumerate() {
        let pa = p[anchor];
        let row = &t.table[a * n..(a + 1) * n];
        for k in 0..n {
            let d = sub(p[k], pa);
            let dist = norm(d);
            if dist > row[k] {
                sc.corr[k] = add(sc.corr[k], add(pa, scale(d, row[k] / dist)));
                sc.count[k] += 1;
            }
        }
    }
    for k in 0..n {
        if sc.count[k] > 0 && w[k] > 0.0 {
            p[k] = scale(sc.corr[k], 1.0 / sc.count[k] as f64);
        }
    }
}

/// All pairs (a < b) of points at most `radius` apart (the pairs of a k-d tree's
/// `query_pairs`), ordered by a, through a spatial hash of cells of size `radius` (Teschner et
/// al. 2003): a table of about twice as many buckets as points, filled by a counting sort, and
/// the 27 cells around each point looked up by their hash. Points of other cells that share a
/// bucket are rejected by the distance test.
pub fn close_pairs(q: &[Vec3], radius: f64) -> Vec<(usize, usize)> {
    let n = q.len();
    if n == 0 {
        return Vec::new();
    }
    let size = (2 * n).next_power_of_two();
    let mask = size - 1;
    let inv = 1.0 / radius;
    let cells: Vec<[i64; 3]> = q
        .iter()
        .map(|p| {
            [
                (p[0] * inv).floor() as i64,
                (p[1] * inv).floor() as i64,
                (p[2] * inv).floor() as i64,
            ]
        })
        .collect();
    let hash = |c: [i64; 3]| -> usize {
        (c[0].wrapping_mul(73_856_093)
            ^ c[1].wrapping_mul(19_349_663)
            ^ c[2].wrapping_mul(83_492_791)) as usize
            & mask
    };
    let mut start = vec![0usize; size + 1];
    for c in &cells {
        start[hash(*c) + 1] += 1;
    }
    for k in 0..size {
        start[k + 1] += start[k];
    }
    let mut fill = start.clone();
    let mut order = vec![0usize; n];
    for (k, c) in cells.iter().enumerate() {
        let h = hash(*c);
        order[fill[h]] = k;
        fill[h] += 1;
    }
    let r2 = radius * radius;
    let mut out = Vec::new();
    for a in 0..n {
        let c = cells[a];
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let h = hash([c[0] + dx, c[1] + dy, c[2] + dz]);
                    for &b in &order[start[h]..start[h + 1]] {
                        if b > a {
                            let d = sub(q[a], q[b]);
                            if dot(d, d) <= r2 {
                                out.push((a, b));
                            }
                        }
                    }
                }
            }
        }
    }
    // Two neighbour cells of a point may share a bucket: their points were read twice.
    out.sort_unstable();
    out.dedup();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn lcg(seed: &mut u64) -> f64 {
        *seed = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (*seed >> 11) as f64 / (1u64 << 53) as f64
    }

    #[test]
    fn close_pairs_match_brute_force() {
        let mut s = 7u64;
        let q: Vec<Vec3> = (0..400)
            .map(|_| {
                [
                    lcg(&mut s) * 0.2,
                    lcg(&mut s) * 0.2,
                    lcg(&mut s) * 0.05 - 0.3,
                ]
            })
            .collect();
        let r = 0.015;
        let mut brute = Vec::new();
        for a in 0..q.len() {
            for b in a + 1..q.len() {
                if norm(sub(q[a], q[b])) <= r {
                    brute.push((a, b));
                }
            }
        }
        assert!(!brute.is_empty());
        assert_eq!(close_pairs(&q, r), brute);
    }

    fn two_triangles() -> Model {
        // A square of two triangles, 10 cm sides, one stretch constraint per edge.
        let tri = vec![[0, 1, 2], [0, 2, 3]];
        let edges = [(0, 1), (1, 2), (2, 3), (3, 0), (0, 2)];
        let colours = edges
            .iter()
            .map(|&(i, j)| Constraints {
                i: vec![i],
                j: vec![j],
                rest: vec![if (i, j) == (0, 2) {
                    0.1 * 2f64.sqrt()
                } else {
                    0.1
                }],
                k: vec![1.0],
            })
            .collect();
        Model::new(
            tri,
            vec![100.0; 4],
            colours,
            Constraints::default(),
            vec![],
            0.01,
        )
        .unwrap()
    }

    #[test]
    fn a_pinned_square_hangs_below_its_pins_without_stretching_much() {
        let m = two_triangles();
        let mut x = vec![
            [0.0, 0.0, 0.0],
            [0.1, 0.0, 0.0],
            [0.1, 0.0, -0.1],
            [0.0, 0.0, -0.1],
        ];
        let mut v = vec![[0.0; 3]; 4];
        let pins = [0, 1];
        let pos = [x[0], x[1]];
        for _ in 0..120 {
            m.step(
                &mut x,
                &mut v,
                &pins,
                &pos,
                &[],
                None,
                None,
                &StepOptions::default(),
            );
        }
        assert_eq!(x[0], pos[0]);
        assert!(x[2][2] < -0.09 && x[3][2] < -0.09);
        assert!((norm(sub(x[2], x[3])) - 0.1).abs() < 0.005);
    }

    #[test]
    fn capsule_pushes_points_to_its_surface_and_leaves_pinned_ones() {
        let cap = Capsule {
            a: [0.0, -1.0, 0.0],
            b: [0.0, 1.0, 0.0],
            radius: 0.01,
        };
        let mut p = vec![[0.005, 0.0, 0.0], [0.0, 0.3, 0.004], [0.5, 0.0, 0.0]];
        push_out_of_capsule(&mut p, &[1.0, 0.0, 1.0], &cap, 0.005);
        assert!((norm([p[0][0], 0.0, p[0][2]]) - 0.015).abs() < 1e-12);
        assert_eq!(p[1], [0.0, 0.3, 0.004]);
        assert_eq!(p[2], [0.5, 0.0, 0.0]);
    }

    #[test]
    fn clip_releases_a_vertex_lifted_out_and_holds_the_others() {
        let mut clip = Clip::new(
            vec![0, 1],
            vec![[0.0; 3], [0.1, 0.0, 0.0]],
            vec![true, true],
            &[[0, 1], [1, 2]],
            &[0.1, 0.1],
            0.015,
            0.02,
        );
        let mut p = vec![[0.0, 0.005, 0.02], [0.1, 0.004, -0.01], [0.2, 0.0, 0.0]];
        clip.project(&mut p);
        assert_eq!(clip.seated, vec![false, true]);
        assert_eq!(p[0], [0.0, 0.005, 0.02]);
        assert_eq!(p[1], [0.1, 0.0, 0.0]);
    }

    /// Two single-triangle layers (vertices 0-2 and 3-5) 4 mm apart, unit masses, 1 cm
    /// thickness, and their positions.
    fn two_triangle_layers() -> (Model, Vec<Vec3>) {
        let m = Model::new(
            vec![[0, 1, 2], [3, 4, 5]],
            vec![1.0; 6],
            vec![],
            Constraints::default(),
            vec![],
            0.01,
        )
        .unwrap();
        let p = vec![
            [0.0, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [0.0, 0.3, 0.0],
            [0.0, 0.0, 0.004],
            [0.3, 0.0, 0.004],
            [0.0, 0.3, 0.004],
        ];
        (m, p)
    }

    #[test]
    fn pressed_layers_are_pushed_to_the_thickness() {
        // Two single-triangle layers 4 mm apart, thickness 1 cm: one projection separates
        // each vertex pair by half the missing distance per side (averaged).
        let (m, mut p) = two_triangle_layers();
        let pairs = m.contacts(&p, 0.015);
        // The vertex pairs and the centroid pair.
        assert_eq!(pairs, vec![(0, 3), (1, 4), (2, 5), (6, 7)]);
        let mut sc = Scratch::default();
        m.self_collide(&mut p, &[1.0; 6], &pairs, None, None, false, &mut sc);
        assert!((p[3][2] - p[0][2] - 0.01).abs() < 1e-12);
    }

    #[test]
    fn the_conserving_contact_pass_separates_a_vertex_from_a_centroid_and_keeps_momentum() {
        // A vertex 4 mm above the second triangle's centroid, masses unequal: one pass puts
        // them a thickness apart, the centroid side moving by its share, and the mass-weighted
        // sum of the corrections is zero. The averaged pass moves the whole push onto each of
        // the centroid's vertices and shifts the centre of mass.
        let (mut m, _) = two_triangle_layers();
        m.inv_mass = vec![2.0, 1.0, 1.0, 1.0, 3.0, 0.5];
        let mut start = vec![
            [0.1, 0.1, 0.004],
            [0.5, 0.0, 0.004],
            [0.0, 0.5, 0.004],
            [0.0, 0.0, 0.0],
            [0.3, 0.0, 0.0],
            [0.0, 0.3, 0.0],
        ];
        // Move the lone vertex's partners away so that only (vertex 0, centroid 7) touches.
        start[1] = [0.6, 0.6, 0.3];
        start[2] = [0.7, 0.6, 0.3];
        let pairs = vec![(0, 7)];
        let w = m.inv_mass.clone();
        let mut sc = Scratch::default();
        let mut p = start.clone();
        m.self_collide_conserving(&mut p, &w, &pairs, None, None, &mut sc);
        let centroid = scale(add(add(p[3], p[4]), p[5]), 1.0 / 3.0);
        assert!((norm(sub(p[0], centroid)) - 0.01).abs() < 1e-12);
        let momentum = |p: &[Vec3]| {
            let mut s = [0.0; 3];
            for (k, q) in p.iter().enumerate() {
                s = add(s, scale(sub(*q, start[k]), 1.0 / w[k]));
            }
            s
        };
        assert!(norm(momentum(&p)) < 1e-15);
        let mut q = start.clone();
        m.self_collide(&mut q, &w, &pairs, None, None, false, &mut sc);
        assert!(norm(momentum(&q)) > 1e-4);
    }

    #[test]
    fn a_layer_pressed_on_held_cloth_takes_the_whole_overlap_when_mass_weighted() {
        let (m, start) = two_triangle_layers();
        // The first layer is held (inverse mass 0).
        let w = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0];
        let pairs = m.contacts(&start, 0.015);
        let mut sc = Scratch::default();
        let mut p = start.clone();
        m.self_collide(&mut p, &w, &pairs, None, None, true, &mut sc);
        assert_eq!(p[0], start[0]);
        assert!((p[3][2] - 0.01).abs() < 1e-12);
        // Half and half: the free layer moves half the overlap.
        let mut p = start.clone();
        m.self_collide(&mut p, &w, &pairs, None, None, false, &mut sc);
        assert!((p[3][2] - 0.007).abs() < 1e-12);
    }
}
