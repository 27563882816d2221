//! Operation counts of one selection: the cost model the docs and tests bound.

/// How much work a selection did past the one pass over the image, in elementary steps.
///
/// Every count is of O(1) steps, so their sum is a machine-independent measure of cost that
/// tests can bound in terms of the number of collar pixels (a timing would be flaky).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Work {
    /// Column look-ups of the nearest-inner-pixel step (the vertical distance of one column
    /// that holds inner pixels, at one row).
    pub column_lookups: u64,
    /// Parabolas pushed into a lower envelope.
    pub envelope_sites: u64,
    /// Coarse-grid cells visited to bound the distance of an outer pixel far from the others.
    pub grid_cells: u64,
    /// Additions and subtractions of one pixel's or one column's values in the flatness
    /// window sums.
    pub window_updates: u64,
    /// Pairs of a left and a right candidate compared by a minimum separation.
    pub pair_checks: u64,
    /// Rows of outer pixels counted to find that a stray pixel is no candidate's neighbour
    /// (so its nearest inner pixel is not needed).
    pub skip_checks: u64,
}

impl Work {
    /// The sum of all counts.
    pub fn total(&self) -> u64 {
        self.column_lookups
            + self.envelope_sites
            + self.grid_cells
            + self.window_updates
            + self.pair_checks
            + self.skip_checks
    }
}
