//! Buffers kept per thread between selections, so that a call reuses the previous call's
//! memory instead of asking the kernel for fresh pages.
//!
//! A selection on a large collar allocates about 2 MB of lists (pixels, offsets, window
//! values). Freed at the end of a call, glibc hands the top of its heap back to the kernel
//! whenever the freed block is large, and the next call faults every page in again: in a
//! Python process that was a quarter of a 1.4 ms call. Each thread keeps its buffers instead
//! (at most [`MAX_BUFFERS`], each at most [`MAX_BYTES`]), cleared; a thread's buffers are freed
//! when it ends. Thread-local state survives `fork` with the forking thread, so this keeps the
//! core fork-safe.

use std::any::Any;
use std::cell::RefCell;
use std::fmt;
use std::ops::{Deref, DerefMut};

/// Most buffers a thread keeps.
pub const MAX_BUFFERS: usize = 48;
/// Largest buffer a thread keeps, in bytes: a collar of a few million pixels does not pin its
/// lists in memory after the call.
pub const MAX_BYTES: usize = 16 << 20;

thread_local! {
    static FREE: RefCell<Vec<Box<dyn Any>>> = const { RefCell::new(Vec::new()) };
}

/// An empty `Vec<T>`, with the capacity of a buffer this thread gave back when it has one.
fn take<T: 'static>() -> Vec<T> {
    FREE.try_with(|free| {
        let mut free = free.try_borrow_mut().ok()?;
        // The largest kept buffer of the type, so the lists that grow largest get it.
        let i = (0..free.len())
            .filter_map(|i| free[i].downcast_ref::<Vec<T>>().map(|v| (v.capacity(), i)))
            .max()?
            .1;
        free.swap_remove(i).downcast::<Vec<T>>().ok().map(|v| *v)
    })
    .ok()
    .flatten()
    .unwrap_or_default()
}

/// Keeps `v`'s memory for this thread's next [`take`] (cleared), within the limits.
fn give<T: 'static>(mut v: Vec<T>) {
    if v.capacity() == 0 || v.capacity().saturating_mul(size_of::<T>()) > MAX_BYTES {
        return;
    }
    v.clear();
    // During thread teardown the list may be gone; the buffer is then simply freed.
    let _ = FREE.try_with(|free| {
        if let Ok(mut free) = free.try_borrow_mut() {
            if free.len() < MAX_BUFFERS {
                free.push(Box::new(v));
            }
        }
    });
}

/// A `Vec<T>` whose memory comes from, and goes back to, this thread's kept buffers.
pub struct Pooled<T: 'static>(Vec<T>);

impl<T: 'static> Pooled<T> {
    /// Empty, with a kept buffer's capacity.
    pub fn new() -> Self {
        Pooled(take())
    }

    /// `n` copies of `value`.
    pub fn filled(n: usize, value: T) -> Self
    where
        T: Clone,
    {
        let mut v = Self::new();
        v.resize(n, value);
        v
    }

    /// The list, no longer kept.
    pub fn into_vec(mut self) -> Vec<T> {
        std::mem::take(&mut self.0)
    }
}

impl<T: 'static> Default for Pooled<T> {
    fn default() -> Self {
        Self::new()
    }
}

impl<T: 'static> Drop for Pooled<T> {
    fn drop(&mut self) {
        give(std::mem::take(&mut self.0));
    }
}

impl<T: 'static> Deref for Pooled<T> {
    type Target = Vec<T>;
    fn deref(&self) -> &Vec<T> {
        &self.0
    }
}

impl<T: 'static> DerefMut for Pooled<T> {
    fn deref_mut(&mut self) -> &mut Vec<T> {
        &mut self.0
    }
}

impl<T: Clone + 'static> Clone for Pooled<T> {
    fn clone(&self) -> Self {
        let mut v = Self::new();
        v.extend_from_slice(&self.0);
        v
    }
}

impl<T: fmt::Debug + 'static> fmt::Debug for Pooled<T> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        self.0.fmt(f)
    }
}

impl<T: PartialEq + 'static> PartialEq for Pooled<T> {
    fn eq(&self, other: &Self) -> bool {
        self.0 == other.0
    }
}

impl<T: 'static> FromIterator<T> for Pooled<T> {
    fn from_iter<I: IntoIterator<Item = T>>(iter: I) -> Self {
        let mut v = Self::new();
        v.extend(iter);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_buffer_given_back_is_reused_cleared_and_big_ones_are_not_kept() {
        let mut a: Pooled<u64> = Pooled::new();
        a.extend(0..1000);
        let cap = a.capacity();
        drop(a);
        let b: Pooled<u64> = Pooled::new();
        assert!(b.is_empty());
        assert_eq!(b.capacity(), cap);
        // Another type does not take it.
        let c: Pooled<u32> = Pooled::new();
        assert_eq!(c.capacity(), 0);
        drop(b);
        let big: Pooled<u8> = Pooled::filled(MAX_BYTES + 1, 0);
        drop(big);
        assert_eq!(Pooled::<u8>::new().capacity(), 0);
        assert_eq!(Pooled::filled(3, 7u16).into_vec(), vec![7, 7, 7]);
    }
}
