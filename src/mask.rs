//! The collar as the core sees it: outer/inner classes cropped to their bounding box.

use ndarray::ArrayView2;

/// Class codes of [`Collar::class`].
pub const OTHER: u8 = 0;
pub const OUTER: u8 = 1;
pub const INNER: u8 = 2;

/// The outer and inner edge pixels of a label mask, cropped to the bounding box of both.
///
/// Every later step works inside this box only: the nearest inner pixel of an outer pixel and
/// the flatness window of a candidate never need pixels outside it.
#[derive(Debug, Clone)]
pub struct Collar {
    /// Row and column of the box's top-left pixel in the image.
    pub row0: usize,
    pub col0: usize,
    pub height: usize,
    pub width: usize,
    /// Row-major over the box: [`OUTER`], [`INNER`] or [`OTHER`].
    pub class: Vec<u8>,
    /// Box indices of the outer pixels in row-major order. Per-pixel results of the later
    /// steps are lists aligned with this one, so no step allocates per box pixel what only
    /// outer pixels need (a segmentation with stray blobs has a box as large as the image).
    pub outer: Vec<usize>,
    pub n_outer: usize,
    pub n_inner: usize,
    /// Mean (u, v) of outer and inner pixels in image coordinates; `None` when both are empty.
    pub centre: Option<(f64, f64)>,
}

impl Collar {
    /// Crops `mask` to its collar. Pixels equal to `outer` are outer edge, equal to `inner`
    /// inner edge; a label equal to both counts as outer.
    pub fn from_labels<T: Copy + PartialEq>(mask: ArrayView2<'_, T>, outer: T, inner: T) -> Self {
        let is_collar = |v: &T| *v == outer || *v == inner;
        // Pass 1, the only one over the whole image: the box. A row is first tested with a
        // branch-free count (vectorised for contiguous rows), and only rows that hold collar
        // pixels are searched for their first and last one.
        let (mut r_lo, mut r_hi, mut c_lo, mut c_hi) = (usize::MAX, 0usize, usize::MAX, 0usize);
        for (r, row) in mask.rows().into_iter().enumerate() {
            let (first, last) = match row.as_slice() {
                Some(slice) => {
                    let hits = slice
                        .iter()
                        .fold(0usize, |n, v| n + usize::from(is_collar(v)));
                    if hits == 0 {
                        continue;
                    }
                    (
                        slice.iter().position(is_collar),
                        slice.iter().rposition(is_collar),
                    )
                }
                None => (row.iter().position(is_collar), {
                    let n = row.len();
                    row.iter().rev().position(is_collar).map(|k| n - 1 - k)
                }),
            };
            if let (Some(first), Some(last)) = (first, last) {
                r_lo = r_lo.min(r);
                r_hi = r;
                c_lo = c_lo.min(first);
                c_hi = c_hi.max(last);
            }
        }
        if r_lo == usize::MAX {
            return Collar {
                row0: 0,
                col0: 0,
                height: 0,
                width: 0,
                class: Vec::new(),
                outer: Vec::new(),
                n_outer: 0,
                n_inner: 0,
                centre: None,
            };
        }
        // Pass 2, over the box: classes, counts and the centre. u64 sums are exact for any
        // image that fits in memory, so the centre is exact too.
        let height = r_hi - r_lo + 1;
        let width = c_hi - c_lo + 1;
        let mut class = vec![OTHER; height * width];
        let mut outer_list = Vec::new();
        let mut n_inner = 0usize;
        let (mut sum_u, mut sum_v) = (0u64, 0u64);
        for r in 0..height {
            let row = mask.row(r_lo + r);
            let dst = &mut class[r * width..(r + 1) * width];
            for (c, slot) in dst.iter_mut().enumerate() {
                let value = row[c_lo + c];
                let k = if value == outer {
                    outer_list.push(r * width + c);
                    OUTER
                } else if value == inner {
                    n_inner += 1;
                    INNER
                } else {
                    continue;
                };
                *slot = k;
                sum_u += (c_lo + c) as u64;
                sum_v += (r_lo + r) as u64;
            }
        }
        let n_outer = outer_list.len();
        let n = (n_outer + n_inner) as f64;
        Collar {
            row0: r_lo,
            col0: c_lo,
            height,
            width,
            class,
            outer: outer_list,
            n_outer,
            n_inner,
            centre: Some((sum_u as f64 / n, sum_v as f64 / n)),
        }
    }

    /// (row, column) in the box of the k-th outer pixel.
    #[inline]
    pub fn outer_rc(&self, k: usize) -> (usize, usize) {
        let i = self.outer[k];
        (i / self.width, i % self.width)
    }
}
