//! Heap use of the process, for reporting what a registration needs (`focusreg bench`): a
//! global allocator that counts the bytes it holds and the most it held since the last reset.
//!
//! The binary installs [`CountingAllocator`]; a program that does not gets `None` from
//! [`peak_since`], not a made-up zero. Counting costs two relaxed atomic operations per
//! allocation, and a third when a new peak is reached.

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

static CURRENT: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);

/// The system allocator, counting.
pub struct CountingAllocator;

// SAFETY: every call is forwarded unchanged to the system allocator; the counters are plain
// atomics that never affect what is allocated.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        // SAFETY: the caller upholds `GlobalAlloc::alloc`'s contract, passed on as is.
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for `alloc`.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            grew(layout.size());
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by this allocator (that is, by `System`) with `layout`.
        unsafe { System.dealloc(ptr, layout) };
        CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as for `dealloc`, and `new_size` is the caller's valid request.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            CURRENT.fetch_sub(layout.size(), Ordering::Relaxed);
            grew(new_size);
        }
        p
    }
}

#[inline]
fn grew(size: usize) {
    let now = CURRENT.fetch_add(size, Ordering::Relaxed) + size;
    if now > PEAK.load(Ordering::Relaxed) {
        PEAK.fetch_max(now, Ordering::Relaxed);
    }
    if !INSTALLED.load(Ordering::Relaxed) {
        INSTALLED.store(true, Ordering::Relaxed);
    }
}

/// A point to measure from: the bytes held now, which also become the peak.
#[derive(Debug, Clone, Copy)]
pub struct Mark {
    held: usize,
}

/// Starts a measurement (resets the peak to what is held now).
pub fn mark() -> Mark {
    let held = CURRENT.load(Ordering::Relaxed);
    PEAK.store(held, Ordering::Relaxed);
    Mark { held }
}

/// The most bytes held above `mark` since it was taken, or `None` when the counting
/// allocator is not the program's allocator. With other threads allocating meanwhile, their
/// share is in it too: it measures the process.
pub fn peak_since(mark: Mark) -> Option<usize> {
    INSTALLED.load(Ordering::Relaxed).then(|| PEAK.load(Ordering::Relaxed).saturating_sub(mark.held))
}

#[cfg(test)]
mod tests {
    /// The library's own tests run on the system allocator: no figure rather than zero.
    #[test]
    fn without_the_counting_allocator_there_is_no_figure() {
        let m = super::mark();
        let v = vec![0u8; 1 << 20];
        assert_eq!(super::peak_since(m), None);
        drop(v);
    }
}
