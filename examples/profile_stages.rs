//! Times each stage of the selection on a 750x750 elliptic collar (a development aid).
//!
//! `STRAYS=n` adds n stray label pixels (outer or inner, in small blobs) all over the image,
//! as a trained network's segmentation has; `MASK=path` reads a raw 750x750 uint8 label image
//! instead of drawing the ring; `DEPTH=path` reads its raw 750x750 uint16 depth (default a
//! flat 800 mm); `N` is the number of repetitions (default 50). Prints the fastest and the
//! median run of each stage and of the whole `select`.
use graspsel::flatness::{flatness_grid, Flatness};
use graspsel::mask::Collar;
use graspsel::nearest::outward_offsets;
use graspsel::select::{select, SelectParams};
use graspsel::Work;
use ndarray::Array2;
use std::time::Instant;

fn main() {
    let (h, w) = (750usize, 750usize);
    let (cy, cx, rx, ry) = (240.0, 375.0, 120.0, 82.0);
    let raw = std::env::var("MASK")
        .ok()
        .map(|p| std::fs::read(p).expect("MASK file"));
    let ring = |(r, c): (usize, usize)| {
        let e = (((c as f64 - cx) / rx).powi(2) + ((r as f64 - cy) / ry).powi(2)).sqrt();
        let d = (e - 1.0) * ry;
        if (0.0..34.0).contains(&d) {
            2u8
        } else if (34.0..56.0).contains(&d) {
            1
        } else {
            3
        }
    };
    let mut mask = match raw {
        Some(bytes) => Array2::from_shape_vec((h, w), bytes).expect("750x750 bytes"),
        None => Array2::from_shape_fn((h, w), ring),
    };
    let env = |name: &str, default: usize| {
        std::env::var(name)
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(default)
    };
    let mut state = 0x9e3779b97f4a7c15u64;
    let mut next = move |n: usize| {
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        (state % n as u64) as usize
    };
    // Blobs of 1-4 x 1-4 pixels until `STRAYS` pixels are painted.
    let mut strays = env("STRAYS", 0);
    while strays > 0 {
        let (r, c, bh, bw, label) = (
            next(h - 4),
            next(w - 4),
            1 + next(4),
            1 + next(4),
            1 + next(2),
        );
        for rr in r..r + bh {
            for cc in c..c + bw {
                if strays > 0 {
                    mask[[rr, cc]] = label as u8;
                    strays -= 1;
                }
            }
        }
    }
    let n = env("N", 50);
    // The fastest and the median of n runs: on a shared machine the mean mostly measures
    // other processes.
    fn fastest<T>(n: usize, mut f: impl FnMut() -> T) -> (String, T) {
        let mut times = Vec::with_capacity(n);
        let mut out = f();
        for _ in 0..n {
            let t = Instant::now();
            out = f();
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
        times.sort_by(f64::total_cmp);
        (
            format!("{:.3} ms (median {:.3})", times[0], times[n / 2]),
            out,
        )
    }
    let (t, collar) = fastest(n, || Collar::from_labels(mask.view(), 1, 2).expect("mask"));
    println!("collar   {t}");
    let (t, (off, work)) = fastest(n, || {
        let mut work = Work::default();
        (outward_offsets(&collar, &mut work), work)
    });
    println!("offsets  {t}  {work:?}");
    let (t, work) = fastest(n, || {
        let mut work = Work::default();
        std::hint::black_box(flatness_grid(
            &collar,
            off.as_deref().map(Vec::as_slice),
            3,
            6,
            Flatness::Paper,
            &mut work,
        ));
        work
    });
    println!(
        "flatness {t}  (outer {}, inner {}) {work:?}",
        collar.n_outer, collar.n_inner
    );
    let depth = match std::env::var("DEPTH") {
        Ok(p) => {
            let bytes = std::fs::read(p).expect("DEPTH file");
            let v: Vec<u16> = bytes
                .chunks_exact(2)
                .map(|b| u16::from_ne_bytes([b[0], b[1]]))
                .collect();
            Array2::from_shape_vec((h, w), v).expect("750x750 uint16")
        }
        Err(_) => Array2::from_elem((h, w), 800u16),
    };
    let params = SelectParams::new(3, None, Flatness::Paper, 0.001).expect("params");
    let (t, sel) = fastest(n, || {
        select(mask.view(), 1, 2, depth.view(), &params, None).expect("select")
    });
    let px: Vec<_> = sel.grasps.iter().map(|g| (g.side, g.u, g.v)).collect();
    println!("select   {t}  {px:?}  {:?}", sel.work);
}
