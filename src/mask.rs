//! The collar as the core sees it: sparse lists of its outer and inner pixels.

use ndarray::ArrayView2;

use crate::error::{Error, Result};

/// Largest number of rows or columns of a mask: squared distances on it then stay below
/// 2^61, comfortably inside an `i64`, and offsets fit in an `i32`.
pub const MAX_SIDE: usize = 1 << 30;

/// The outer and inner edge pixels of a label mask, as lists.
///
/// One pass over the image finds them; every later step works on these lists only, so its
/// cost follows the number of collar pixels, not the image's area or the collar's bounding
/// box (a segmentation with stray blobs has a box as large as the image).
#[derive(Debug, Clone)]
pub struct Collar {
    /// (rows, columns) of the image.
    pub shape: (usize, usize),
    /// (row, column) of every outer pixel, in row-major order. Per-pixel results of the later
    /// steps are lists aligned with this one.
    pub outer: Vec<(u32, u32)>,
    /// The columns that hold inner pixels, increasing.
    pub inner_cols: Vec<u32>,
    /// Column `inner_cols[j]` holds inner pixels at rows
    /// `inner_rows[inner_start[j]..inner_start[j + 1]]`, increasing.
    pub inner_start: Vec<u32>,
    pub inner_rows: Vec<u32>,
    pub n_outer: usize,
    pub n_inner: usize,
    /// Runs of `outer` that share a row, by row.
    rows: Vec<(usize, std::ops::Range<usize>)>,
    /// Mean (u, v) of outer and inner pixels in image coordinates; `None` when both are empty.
    pub centre: Option<(f64, f64)>,
}

impl Collar {
    /// The collar of `mask`. Pixels equal to `outer` are outer edge, equal to `inner` inner
    /// edge; a label equal to both counts as outer.
    pub fn from_labels<T: Copy + PartialEq>(
        mask: ArrayView2<'_, T>,
        outer: T,
        inner: T,
    ) -> Result<Self> {
        let (h, w) = mask.dim();
        if h >= MAX_SIDE || w >= MAX_SIDE {
            return Err(Error::invalid(
                "mask",
                format!("at most {} rows and columns, got ({h}, {w})", MAX_SIDE - 1),
            ));
        }
        let is_collar = |v: &T| *v == outer || *v == inner;
        let mut outer_px = Vec::new();
        // Inner pixels in row-major order first; regrouped by column below.
        let mut inner_px: Vec<(u32, u32)> = Vec::new();
        // u64 sums are exact for any image that fits in memory, so the centre is exact too.
        let (mut sum_u, mut sum_v) = (0u64, 0u64);
        let mut take = |r: usize, c: usize, v: T| {
            let p = (r as u32, c as u32);
            if v == outer {
                outer_px.push(p);
            } else if v == inner {
                inner_px.push(p);
            } else {
                return;
            }
            sum_u += c as u64;
            sum_v += r as u64;
        };
        // The only pass over the whole image, in chunks of CHUNK pixels: a chunk is first
        // tested with a branch-free count (vectorised), and only chunks that hold collar
        // pixels are walked pixel by pixel.
        const CHUNK: usize = 32;
        for (r, row) in mask.rows().into_iter().enumerate() {
            match row.as_slice() {
                Some(slice) => {
                    for (i, chunk) in slice.chunks(CHUNK).enumerate() {
                        // A byte-wide OR, so that a byte mask vectorises 32 pixels at once.
                        let any = chunk.iter().fold(0u8, |n, v| n | u8::from(is_collar(v)));
                        if any == 0 {
                            continue;
                        }
                        for (j, &v) in chunk.iter().enumerate() {
                            take(r, i * CHUNK + j, v);
                        }
                    }
                }
                None => {
                    for (c, &v) in row.iter().enumerate() {
                        take(r, c, v);
                    }
                }
            }
        }
        let (n_outer, n_inner) = (outer_px.len(), inner_px.len());
        let n = (n_outer + n_inner) as f64;
        let centre = (n_outer + n_inner > 0).then(|| (sum_u as f64 / n, sum_v as f64 / n));
        // Counting sort by column keeps each column's rows increasing.
        let mut count = vec![0u32; w + 1];
        for &(_, c) in &inner_px {
            count[c as usize + 1] += 1;
        }
        let mut inner_cols = Vec::new();
        let mut inner_start = Vec::new();
        let mut offset = 0u32;
        let mut slot = vec![0u32; w];
        for c in 0..w {
            let k = count[c + 1];
            if k > 0 {
                inner_cols.push(c as u32);
                inner_start.push(offset);
                slot[c] = offset;
                offset += k;
            }
        }
        inner_start.push(offset);
        let mut inner_rows = vec![0u32; n_inner];
        for &(r, c) in &inner_px {
            let s = &mut slot[c as usize];
            inner_rows[*s as usize] = r;
            *s += 1;
        }
        Ok(Collar {
            shape: (h, w),
            rows: runs(&outer_px),
            outer: outer_px,
            inner_cols,
            inner_start,
            inner_rows,
            n_outer,
            n_inner,
            centre,
        })
    }

    /// (row, column) in the image of the k-th outer pixel.
    #[inline]
    pub fn outer_rc(&self, k: usize) -> (usize, usize) {
        let (r, c) = self.outer[k];
        (r as usize, c as usize)
    }

    /// Runs of outer pixels that share a row: (row, range of indices into `outer`), by row.
    pub fn outer_rows(&self) -> &[(usize, std::ops::Range<usize>)] {
        &self.rows
    }
}

/// [`Collar::outer_rows`] of a row-major list.
fn runs(outer: &[(u32, u32)]) -> Vec<(usize, std::ops::Range<usize>)> {
    let mut runs = Vec::new();
    let mut begin = 0;
    for k in 1..=outer.len() {
        if k == outer.len() || outer[k].0 != outer[begin].0 {
            runs.push((outer[begin].0 as usize, begin..k));
            begin = k;
        }
    }
    runs
}
