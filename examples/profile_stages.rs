//! Times each stage of the selection on a 750x750 elliptic collar (a development aid).
use _core::flatness::{flatness_grid, Flatness};
use _core::mask::Collar;
use _core::nearest::outward_offsets;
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
    // MASK=path reads a raw 750x750 uint8 label image instead of drawing the ring.
    let mask = match raw {
        Some(bytes) => Array2::from_shape_vec((h, w), bytes).expect("750x750 bytes"),
        None => Array2::from_shape_fn((h, w), ring),
    };
    let n: usize = std::env::var("N")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(50);
    let t = Instant::now();
    let mut collar = None;
    for _ in 0..n {
        collar = Some(Collar::from_labels(mask.view(), 1, 2));
    }
    println!(
        "collar   {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let collar = collar.unwrap();
    let t = Instant::now();
    let mut off = None;
    for _ in 0..n {
        off = outward_offsets(&collar);
    }
    println!(
        "offsets  {:.3} ms",
        t.elapsed().as_secs_f64() * 1e3 / n as f64
    );
    let t = Instant::now();
    for _ in 0..n {
        std::hint::black_box(flatness_grid(
            &collar,
            off.as_deref(),
            3,
            6,
            Flatness::Paper,
        ));
    }
    println!(
        "flatness {:.3} ms  (box {}x{}, outer {})",
        t.elapsed().as_secs_f64() * 1e3 / n as f64,
        collar.height,
        collar.width,
        collar.n_outer
    );
}
