//! The collar as the core sees it: sparse lists of its outer and inner pixels.

use ndarray::ArrayView2;

use crate::error::{Error, Result};
use crate::pool::Pooled;

/// Largest number of rows or columns of a mask: squared distances on it then stay below
/// 2^61, comfortably inside an `i64`, and offsets fit in an `i32`.
pub const MAX_SIDE: usize = 1 << 30;

/// The outer and inner edge pixels of a label mask, as lists.
///
/// One pass over the image finds them; every later step works on these lists only, so its
/// cost follows the number of collar pixels, not the image's area or the collar's bounding
/// box (a segmentation with stray blobs has a box as large as the image). The lists' memory
/// is kept per thread for the next call ([`crate::pool`]).
#[derive(Debug, Clone)]
pub struct Collar {
    /// (rows, columns) of the image.
    pub shape: (usize, usize),
    /// (row, column) of every outer pixel, in row-major order. Per-pixel results of the later
    /// steps are lists aligned with this one.
    pub outer: Pooled<(u32, u32)>,
    /// The inner pixels that have a 4-neighbour that is not inner (its *edge* pixels), by
    /// column: the nearest inner pixel of any other pixel is one of them, since an inner
    /// pixel whose 4 neighbours are all inner has a neighbour one step towards any other pixel
    /// p that is strictly nearer to p. A band of inner pixels keeps only its two edges.
    /// The columns that hold edge pixels, increasing.
    pub edge_cols: Pooled<u32>,
    /// Column `edge_cols[j]` holds edge pixels at rows
    /// `edge_rows[edge_start[j]..edge_start[j + 1]]`, increasing.
    pub edge_start: Pooled<u32>,
    pub edge_rows: Pooled<u32>,
    pub n_outer: usize,
    pub n_inner: usize,
    /// Runs of `outer` that share a row, by row.
    rows: Pooled<(usize, std::ops::Range<usize>)>,
    /// Mean (u, v) of outer and inner pixels in image coordinates; `None` when both are empty.
    pub centre: Option<(f64, f64)>,
}

/// Pixels tested at once by the pass over the image.
const CHUNK: usize = 32;

/// Per byte value: its number of set bits and the sum of their positions.
const BYTE_BITS: [(u8, u8); 256] = {
    let mut t = [(0u8, 0u8); 256];
    let mut v = 0;
    while v < 256 {
        let mut j = 0;
        while j < 8 {
            if v >> j & 1 == 1 {
                t[v].0 += 1;
                t[v].1 += j as u8;
            }
            j += 1;
        }
        v += 1;
    }
    t
};

/// The number of set bits of `w` and the sum of their positions, a byte at a time (the
/// baseline x86-64 target has no popcount instruction).
#[inline]
fn bits_and_positions(w: u32) -> (usize, u64) {
    let (mut n, mut sum) = (0usize, 0u64);
    for b in 0..4 {
        let (count, positions) = BYTE_BITS[(w >> (8 * b) & 0xff) as usize];
        n += usize::from(count);
        sum += u64::from(positions) + 8 * b as u64 * u64::from(count);
    }
    (n, sum)
}

/// Bit j set where `chunk[j]` is `outer`, and where it is `inner` (`chunk` holds at most
/// [`CHUNK`] pixels). Written as a fixed-length loop of compares, which the compiler turns
/// into vector compares and a byte mask for byte-sized labels.
#[inline]
fn chunk_bits<T: Copy + PartialEq>(chunk: &[T], outer: T, inner: T) -> (u32, u32) {
    let (mut o, mut i) = (0u32, 0u32);
    for (j, &v) in chunk.iter().enumerate() {
        o |= u32::from(v == outer) << j;
        i |= u32::from(v == inner) << j;
    }
    (o, i)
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
        let mut outer_px: Pooled<(u32, u32)> = Pooled::new();
        let mut rows = Pooled::new();
        // The inner pixels as a bitmap (bit j of word `r * per_row + k` is pixel (r, 32k + j),
        // rows padded to whole words) and the indices of its non-zero words, increasing.
        // Zeroing it costs one store per 32 pixels, far below the pass that reads them.
        let per_row = w.div_ceil(CHUNK);
        let mut bits: Pooled<u32> = Pooled::filled(h * per_row, 0);
        let mut words: Pooled<usize> = Pooled::new();
        let mut n_inner = 0usize;
        // u64 sums are exact for any image that fits in memory, so the centre is exact too.
        let (mut sum_u, mut sum_v) = (0u64, 0u64);
        // The only pass over the whole image, in chunks of CHUNK pixels: a chunk is first
        // tested with a branch-free byte-wide OR (vectorised), and only chunks that hold
        // collar pixels are turned into bit masks, whose set bits are the pixels.
        for (r, row) in mask.rows().into_iter().enumerate() {
            let row_start = outer_px.len();
            let mut n_row_inner = 0usize;
            let mut sum_c = 0u64;
            let mut take = |c0: usize, (mut o, mut i): (u32, u32)| {
                i &= !o; // a label equal to both is outer
                if i != 0 {
                    let word = r * per_row + c0 / CHUNK;
                    bits[word] = i;
                    words.push(word);
                    let (n, positions) = bits_and_positions(i);
                    n_row_inner += n;
                    sum_c += (c0 * n) as u64 + positions;
                }
                while o != 0 {
                    let c = c0 + o.trailing_zeros() as usize;
                    outer_px.push((r as u32, c as u32));
                    sum_c += c as u64;
                    o &= o - 1;
                }
            };
            match row.as_slice() {
                Some(slice) => {
                    for (k, chunk) in slice.chunks(CHUNK).enumerate() {
                        let any = chunk.iter().fold(0u8, |n, v| n | u8::from(is_collar(v)));
                        if any != 0 {
                            take(k * CHUNK, chunk_bits(chunk, outer, inner));
                        }
                    }
                }
                None => {
                    let mut chunk = [outer; CHUNK];
                    let mut c0 = 0;
                    while c0 < w {
                        let n = CHUNK.min(w - c0);
                        for (j, slot) in chunk[..n].iter_mut().enumerate() {
                            *slot = row[c0 + j];
                        }
                        take(c0, chunk_bits(&chunk[..n], outer, inner));
                        c0 += n;
                    }
                }
            }
            let found = outer_px.len() - row_start + n_row_inner;
            n_inner += n_row_inner;
            sum_u += sum_c;
            sum_v += (r * found) as u64;
            if outer_px.len() > row_start {
                rows.push((r, row_start..outer_px.len()));
            }
        }
        let n_outer = outer_px.len();
        let n = (n_outer + n_inner) as f64;
        let centre = (n_outer + n_inner > 0).then(|| (sum_u as f64 / n, sum_v as f64 / n));
        // The edge pixels, row-major: inner pixels with a 4-neighbour that is not inner
        // (neighbours outside the image count as not inner), found word by word.
        let mut edge_px: Pooled<(u32, u32)> = Pooled::new();
        for &i in words.iter() {
            let (r, k) = (i / per_row, i % per_row);
            let word = bits[i];
            let up = if r > 0 { bits[i - per_row] } else { 0 };
            let down = if r + 1 < h { bits[i + per_row] } else { 0 };
            let left = (word << 1) | if k > 0 { bits[i - 1] >> 31 } else { 0 };
            let right = (word >> 1)
                | if k + 1 < per_row {
                    bits[i + 1] << 31
                } else {
                    0
                };
            let mut e = word & !(up & down & left & right);
            while e != 0 {
                edge_px.push((r as u32, (k * CHUNK) as u32 + e.trailing_zeros()));
                e &= e - 1;
            }
        }
        // Counting sort by column keeps each column's rows increasing.
        let mut slot: Pooled<u32> = Pooled::filled(w, 0);
        for &(_, c) in edge_px.iter() {
            slot[c as usize] += 1;
        }
        let mut edge_cols = Pooled::new();
        let mut edge_start = Pooled::new();
        let mut offset = 0u32;
        for (c, s) in slot.iter_mut().enumerate() {
            let k = *s;
            if k > 0 {
                edge_cols.push(c as u32);
                edge_start.push(offset);
                *s = offset;
                offset += k;
            }
        }
        edge_start.push(offset);
        let mut edge_rows = Pooled::filled(edge_px.len(), 0u32);
        for &(r, c) in edge_px.iter() {
            let s = &mut slot[c as usize];
            edge_rows[*s as usize] = r;
            *s += 1;
        }
        Ok(Collar {
            shape: (h, w),
            rows,
            outer: outer_px,
            edge_cols,
            edge_start,
            edge_rows,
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

#[cfg(test)]
mod tests {
    use super::*;
    use ndarray::{s, Array2};

    /// Outer pixels (row, column) row-major, edge inner pixels (column, row) by column.
    type Lists = (Vec<(u32, u32)>, Vec<(u32, u32)>);

    /// The lists read pixel by pixel, as the spec states them: an inner pixel is an edge
    /// pixel when one of its 4 neighbours is outside the image or not inner.
    fn literal(m: &Array2<u8>) -> Lists {
        let (h, w) = m.dim();
        let inner_at = |r: usize, c: usize, dr: isize, dc: isize| {
            let (rr, cc) = (r as isize + dr, c as isize + dc);
            rr >= 0
                && cc >= 0
                && (rr as usize) < h
                && (cc as usize) < w
                && m[[rr as usize, cc as usize]] == 2
        };
        let mut outer = Vec::new();
        let mut edge = Vec::new();
        for ((r, c), &v) in m.indexed_iter() {
            match v {
                1 => outer.push((r as u32, c as u32)),
                2 if ![(-1, 0), (1, 0), (0, -1), (0, 1)]
                    .iter()
                    .all(|&(dr, dc)| inner_at(r, c, dr, dc)) =>
                {
                    edge.push((c as u32, r as u32))
                }
                _ => {}
            }
        }
        edge.sort();
        (outer, edge)
    }

    fn lists(collar: &Collar) -> Lists {
        let mut edge = Vec::new();
        for (j, &c) in collar.edge_cols.iter().enumerate() {
            let span = collar.edge_start[j] as usize..collar.edge_start[j + 1] as usize;
            edge.extend(collar.edge_rows[span].iter().map(|&r| (c, r)));
        }
        (collar.outer.to_vec(), edge)
    }

    #[test]
    fn the_chunked_pass_finds_every_pixel_of_contiguous_and_strided_views() {
        let mut state = 0x9e3779b97f4a7c15u64;
        for trial in 0..40 {
            let (h, w) = (1 + trial % 7, 1 + (trial * 13) % 97);
            let m = Array2::from_shape_fn((h, w), |_| {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                // Odd trials are mostly inner, so that interior pixels (not edge) are common,
                // also across the 32-pixel words.
                let labels = if trial % 2 == 0 {
                    [0u8, 1, 2, 3, 0, 0, 0, 0]
                } else {
                    [2u8, 2, 2, 2, 2, 2, 1, 0]
                };
                labels[(state % 8) as usize]
            });
            let views = [
                m.view(),
                m.slice(s![.., ..;-1]),
                m.slice(s![..;2, 1..;3]),
                m.t(),
            ];
            for view in views {
                let owned = view.to_owned();
                let collar = Collar::from_labels(view, 1, 2).unwrap();
                assert_eq!(lists(&collar), literal(&owned), "trial {trial}, {h}x{w}");
                let count = |label| owned.iter().filter(|&&v| v == label).count();
                assert_eq!((collar.n_outer, collar.n_inner), (count(1), count(2)));
                let n = collar.n_outer + collar.n_inner;
                let (su, sv) = owned
                    .indexed_iter()
                    .filter(|(_, &v)| v == 1 || v == 2)
                    .fold((0.0, 0.0), |(a, b), ((r, c), _)| {
                        (a + c as f64, b + r as f64)
                    });
                assert_eq!(
                    collar.centre,
                    (n > 0).then(|| (su / n as f64, sv / n as f64))
                );
                let rows: Vec<usize> = collar.outer_rows().iter().map(|(r, _)| *r).collect();
                let mut want: Vec<usize> = collar.outer.iter().map(|p| p.0 as usize).collect();
                want.dedup();
                assert_eq!(rows, want);
            }
        }
        // A label equal to both classes counts as outer.
        let m = Array2::from_elem((2, 40), 5u8);
        let collar = Collar::from_labels(m.view(), 5, 5).unwrap();
        assert_eq!((collar.n_outer, collar.n_inner), (80, 0));
    }
}
