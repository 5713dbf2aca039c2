//! Heap use of the process, for reporting what a registration needs (`focusreg bench`): a
//! global allocator that counts the bytes it holds and the most it held since the last reset.
//!
//! The binary installs [`CountingAllocator`]; a program that does not gets `None` from
//! [`peak_since`], not a made-up zero. Each thread adds up its allocations and frees in a
//! thread-local balance and passes it to the shared counters only once it reaches
//! [`FLUSH_BYTES`] either way: an atomic counter updated on every allocation bounced between
//! the cores and cost 10-20 % on the parallel neighbour searches (BENCHMARKS 26). The counts
//! are therefore exact to within `FLUSH_BYTES` per thread, far below a registration's MiB.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicBool, AtomicIsize, Ordering};

/// Bytes held by the process as the threads last reported them (signed: one thread may report
/// a free before the thread that allocated it reports the allocation).
static CURRENT: AtomicIsize = AtomicIsize::new(0);
static PEAK: AtomicIsize = AtomicIsize::new(0);

/// A thread's unreported balance is passed on once it reaches this many bytes either way.
pub const FLUSH_BYTES: isize = 64 << 10;

thread_local! {
    /// Constant-initialised and without a destructor, so using it never allocates.
    static PENDING: Cell<isize> = const { Cell::new(0) };
}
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
            changed(layout.size() as isize);
        }
        p
    }

    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        // SAFETY: as for `alloc`.
        let p = unsafe { System.alloc_zeroed(layout) };
        if !p.is_null() {
            changed(layout.size() as isize);
        }
        p
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: `ptr` was allocated by this allocator (that is, by `System`) with `layout`.
        unsafe { System.dealloc(ptr, layout) };
        changed(-(layout.size() as isize));
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        // SAFETY: as for `dealloc`, and `new_size` is the caller's valid request.
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            changed(new_size as isize - layout.size() as isize);
        }
        p
    }
}

/// Adds `delta` bytes to this thread's balance, reporting it once large enough (or at once
/// where the thread's storage is gone, as it is while a thread exits).
#[inline]
fn changed(delta: isize) {
    let full = PENDING.try_with(|p| {
        let v = p.get() + delta;
        if v.abs() >= FLUSH_BYTES {
            p.set(0);
            Some(v)
        } else {
            p.set(v);
            None
        }
    });
    match full {
        Ok(None) => {}
        Ok(Some(v)) => report(v),
        Err(_) => report(delta),
    }
}

fn report(delta: isize) {
    let now = CURRENT.fetch_add(delta, Ordering::Relaxed) + delta;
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
    held: isize,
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
    INSTALLED
        .load(Ordering::Relaxed)
        .then(|| PEAK.load(Ordering::Relaxed).saturating_sub(mark.held).max(0) as usize)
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
