//! Exact nearest inner-edge pixel for every outer-edge pixel (SPEC §2.2).
//!
//! A squared Euclidean distance transform (Meijster, Roerdink and Hesselink 2000) gives the
//! exact minimal squared distance d² in O(pixels) integer arithmetic. The tie-break of the
//! spec, smallest (d², row, column), then needs the first inner pixel in row-major order on
//! the lattice circle of radius² d², which a scan over the circle's rows finds in O(√d²).

use crate::mask::{Collar, INNER, OUTER};

/// Outward offset `(du, dv) = p − q(p)` from the nearest inner pixel q to an outer pixel p.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Offset {
    pub du: i32,
    pub dv: i32,
}

impl Offset {
    /// `(K_cos, K_sin)`: the unit vector from the inner edge to the outer edge.
    #[inline]
    pub fn unit(self) -> (f64, f64) {
        let l = f64::from(self.du).hypot(f64::from(self.dv));
        (f64::from(self.du) / l, f64::from(self.dv) / l)
    }
}

/// Exact squared distance from every pixel of a `height × width` grid to the nearest pixel for
/// which `is_feature` holds. Pixels are row-major. With no feature at all every entry is
/// `u64::MAX`.
pub fn squared_edt(is_feature: &[bool], height: usize, width: usize) -> Vec<u64> {
    assert_eq!(is_feature.len(), height * width, "grid size");
    if height == 0 || width == 0 {
        return Vec::new();
    }
    // Larger than any real distance on the grid, small enough that its square cannot overflow.
    let inf = (height + width) as i64;
    // Phase 1: vertical distance to the nearest feature in the same column.
    let mut g = vec![inf; height * width];
    for c in 0..width {
        if is_feature[c] {
            g[c] = 0;
        }
        for r in 1..height {
            let i = r * width + c;
            g[i] = if is_feature[i] { 0 } else { (g[i - width] + 1).min(inf) };
        }
        for r in (0..height - 1).rev() {
            let i = r * width + c;
            if g[i + width] < g[i] {
                g[i] = g[i + width] + 1;
            }
        }
    }
    // Phase 2: lower envelope of the parabolas (x − i)² + g(i)² along each row.
    let mut out = vec![u64::MAX; height * width];
    let mut s = vec![0i64; width];
    let mut t = vec![0i64; width];
    let w = width as i64;
    for r in 0..height {
        let gr = &g[r * width..(r + 1) * width];
        let f = |x: i64, i: i64| (x - i) * (x - i) + gr[i as usize] * gr[i as usize];
        let sep = |i: i64, u: i64| {
            let gi = gr[i as usize];
            let gu = gr[u as usize];
            (u * u - i * i + gu * gu - gi * gi).div_euclid(2 * (u - i))
        };
        let mut q: i64 = 0;
        s[0] = 0;
        t[0] = 0;
        for u in 1..w {
            while q >= 0 && f(t[q as usize], s[q as usize]) > f(t[q as usize], u) {
                q -= 1;
            }
            if q < 0 {
                q = 0;
                s[0] = u;
            } else {
                let x = 1 + sep(s[q as usize], u);
                if x < w {
                    q += 1;
                    s[q as usize] = u;
                    t[q as usize] = x;
                }
            }
        }
        for u in (0..w).rev() {
            let d = f(u, s[q as usize]);
            // A distance built only from `inf` columns means "no feature on the grid".
            out[r * width + u as usize] = if d >= inf * inf { u64::MAX } else { d as u64 };
            if u == t[q as usize] {
                q -= 1;
            }
        }
    }
    out
}

/// For every outer pixel of the collar, the offset to its nearest inner pixel under the
/// (squared distance, row, column) tie-break. Entries for other pixels, and for all pixels when
/// the collar has no inner pixel, are `None`. Row-major over the collar's box.
pub fn outward_offsets(collar: &Collar) -> Vec<Option<Offset>> {
    let (h, w) = (collar.height, collar.width);
    let mut out = vec![None; h * w];
    if collar.n_inner == 0 || collar.n_outer == 0 {
        return out;
    }
    let is_inner: Vec<bool> = collar.class.iter().map(|&c| c == INNER).collect();
    let d2 = squared_edt(&is_inner, h, w);
    for r in 0..h {
        for c in 0..w {
            let i = r * w + c;
            if collar.class[i] != OUTER {
                continue;
            }
            out[i] = Some(first_on_circle(&is_inner, h, w, r, c, d2[i]));
        }
    }
    out
}

/// The first feature pixel in row-major order at squared distance exactly `d2` from (r, c).
/// `d2` must be the exact minimum, so that such a pixel exists.
fn first_on_circle(is_inner: &[bool], h: usize, w: usize, r: usize, c: usize, d2: u64) -> Offset {
    let radius = d2.isqrt() as i64;
    let (r, c) = (r as i64, c as i64);
    for dy in -radius..=radius {
        let y = r + dy;
        if y < 0 || y >= h as i64 {
            continue;
        }
        let rem = d2 - (dy * dy) as u64;
        let dx = rem.isqrt() as i64;
        if (dx * dx) as u64 != rem {
            continue;
        }
        // Left before right: the smaller column wins a tie.
        for x in [c - dx, c + dx] {
            if x >= 0 && x < w as i64 && is_inner[(y as usize) * w + x as usize] {
                return Offset {
                    du: (c - x) as i32,
                    dv: (r - y) as i32,
                };
            }
        }
    }
    unreachable!("the exact distance transform guarantees a feature on the circle")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute(is_f: &[bool], h: usize, w: usize) -> Vec<u64> {
        let mut out = vec![u64::MAX; h * w];
        for r in 0..h {
            for c in 0..w {
                for rr in 0..h {
                    for cc in 0..w {
                        if is_f[rr * w + cc] {
                            let d = (r.abs_diff(rr).pow(2) + c.abs_diff(cc).pow(2)) as u64;
                            out[r * w + c] = out[r * w + c].min(d);
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn edt_matches_brute_force_on_pseudo_random_grids() {
        let mut state = 0x9e3779b97f4a7c15u64;
        for trial in 0..200 {
            let h = 1 + trial % 13;
            let w = 1 + (trial * 7) % 17;
            let density = 1 + trial % 5;
            let is_f: Vec<bool> = (0..h * w)
                .map(|_| {
                    state ^= state << 13;
                    state ^= state >> 7;
                    state ^= state << 17;
                    state % 10 < density as u64
                })
                .collect();
            assert_eq!(squared_edt(&is_f, h, w), brute(&is_f, h, w), "grid {h}x{w}");
        }
    }

    #[test]
    fn no_feature_gives_max() {
        assert!(squared_edt(&[false; 6], 2, 3).iter().all(|&d| d == u64::MAX));
    }
}
