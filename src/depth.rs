//! Depth samples of the supported dtypes, and the 4-neighbour depth of SPEC §2.5.

use ndarray::ArrayView2;

/// A depth pixel type. `0` and non-finite values mean "no depth".
pub trait DepthSample: Copy + Send + Sync {
    /// The sample in metres, or `None` where the sensor gave no depth.
    fn metres(self, scale: f64) -> Option<f64>;
    /// Integer images are in sensor units (default millimetres), float images in metres.
    const DEFAULT_SCALE: f64;
}

macro_rules! integer_depth {
    ($($t:ty),*) => {$(
        impl DepthSample for $t {
            const DEFAULT_SCALE: f64 = 0.001;
            #[inline]
            fn metres(self, scale: f64) -> Option<f64> {
                (self != 0).then(|| f64::from(self) * scale)
            }
        }
    )*};
}
integer_depth!(u16, u32);

macro_rules! float_depth {
    ($($t:ty),*) => {$(
        impl DepthSample for $t {
            const DEFAULT_SCALE: f64 = 1.0;
            #[inline]
            fn metres(self, scale: f64) -> Option<f64> {
                let z = f64::from(self) * scale;
                // Negative depth is as meaningless as NaN; neither may leak into a pose.
                (z.is_finite() && z > 0.0).then_some(z)
            }
        }
    )*};
}
float_depth!(f32, f64);

/// Mean of the valid depths among the 4 pixels at distance 1 from (row, col), in metres.
pub fn neighbour_depth<D: DepthSample>(
    depth: &ArrayView2<'_, D>,
    row: usize,
    col: usize,
    scale: f64,
) -> Option<f64> {
    let (h, w) = depth.dim();
    let mut sum = 0.0;
    let mut n = 0u32;
    let mut take = |r: usize, c: usize| {
        if let Some(z) = depth[[r, c]].metres(scale) {
            sum += z;
            n += 1;
        }
    };
    if row > 0 {
        take(row - 1, col);
    }
    if row + 1 < h {
        take(row + 1, col);
    }
    if col > 0 {
        take(row, col - 1);
    }
    if col + 1 < w {
        take(row, col + 1);
    }
    let z = sum / f64::from(n);
    (n > 0 && z.is_finite()).then_some(z)
}
