//! A fixed set of ONNX Runtime sessions of one graph, lent out one call at a time.
//!
//! A session is returned to the pool however its call ends, a panic included (the scheduler
//! catches panics per job and the worker goes on, so a session kept by an unwinding call
//! would be lost for good and, once all were lost, every later call would wait for ever). The
//! wait for a free session is bounded too: a call that cannot get one in [`WAIT_LIMIT`] fails
//! with an error instead of hanging its worker.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use super::runtime::LearnedError;

/// Longest wait for a free session: far beyond any call (the graphs run in milliseconds to a
/// few hundred ms), so reaching it means the pool is broken, not busy.
pub const WAIT_LIMIT: Duration = Duration::from_secs(60);

/// Calls that are to panic while holding their session (test faults only; see
/// [`arm_injected_panic`]).
static INJECTED_PANICS: AtomicUsize = AtomicUsize::new(0);

/// Makes the next pooled call panic while it holds its session: the fault tests of the
/// service use it (through `FOCUSREG_TEST_FAULTS`) to show that no session is lost.
pub fn arm_injected_panic() {
    INJECTED_PANICS.fetch_add(1, Ordering::SeqCst);
}

fn take_injected_panic() -> bool {
    INJECTED_PANICS.fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1)).is_ok()
}

pub(super) struct Pool<T> {
    free: Mutex<Vec<T>>,
    ready: Condvar,
    size: usize,
    wait_limit: Duration,
}

/// A borrowed item; puts it back on drop, on unwinding as on return.
struct Lent<'a, T> {
    pool: &'a Pool<T>,
    item: Option<T>,
}

impl<T> Drop for Lent<'_, T> {
    fn drop(&mut self) {
        if let Some(item) = self.item.take() {
            self.pool.free.lock().unwrap_or_else(|p| p.into_inner()).push(item);
            self.pool.ready.notify_one();
        }
    }
}

impl<T> Pool<T> {
    pub(super) fn new(items: Vec<T>) -> Self {
        Self::with_wait_limit(items, WAIT_LIMIT)
    }

    pub(super) fn with_wait_limit(items: Vec<T>, wait_limit: Duration) -> Self {
        let size = items.len();
        Self { free: Mutex::new(items), ready: Condvar::new(), size, wait_limit }
    }

    /// Items free now.
    #[cfg(test)]
    fn available(&self) -> usize {
        self.free.lock().unwrap_or_else(|p| p.into_inner()).len()
    }

    /// Runs `f` on a free item, waiting at most the wait limit for one.
    pub(super) fn with<R>(
        &self,
        f: impl FnOnce(&mut T) -> Result<R, LearnedError>,
    ) -> Result<R, LearnedError> {
        let until = Instant::now() + self.wait_limit;
        let item = {
            let mut free = self.free.lock().unwrap_or_else(|p| p.into_inner());
            loop {
                if let Some(s) = free.pop() {
                    break s;
                }
                let left = until.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Err(LearnedError::Inference(format!(
                        "no free ONNX Runtime session in {:?} ({} in the pool)",
                        self.wait_limit, self.size
                    )));
                }
                free = self.ready.wait_timeout(free, left).unwrap_or_else(|p| p.into_inner()).0;
            }
        };
        let mut lent = Lent { pool: self, item: Some(item) };
        let item = lent.item.as_mut().expect("just lent");
        if take_injected_panic() {
            panic!("injected panic inside an ONNX Runtime session call (FOCUSREG_TEST_FAULTS)");
        }
        f(item)
    }
}

#[cfg(test)]
mod tests {
    use std::panic::{AssertUnwindSafe, catch_unwind};

    use super::*;

    #[test]
    fn a_panicking_call_gives_its_item_back() {
        let pool = Pool::new(vec![1u32, 2]);
        for _ in 0..3 {
            let r = catch_unwind(AssertUnwindSafe(|| {
                pool.with(|_| -> Result<(), LearnedError> { panic!("bug") })
            }));
            assert!(r.is_err());
            assert_eq!(pool.available(), 2, "the item came back after the panic");
        }
        // An injected panic (the service's fault hook) behaves the same.
        arm_injected_panic();
        assert!(catch_unwind(AssertUnwindSafe(|| pool.with(|v| Ok(*v)))).is_err());
        // More calls than items, from more threads than items: all are served.
        let served = AtomicUsize::new(0);
        std::thread::scope(|s| {
            for _ in 0..6 {
                s.spawn(|| {
                    for _ in 0..20 {
                        pool.with(|v| {
                            *v += 1;
                            Ok(())
                        })
                        .unwrap();
                        served.fetch_add(1, Ordering::Relaxed);
                    }
                });
            }
        });
        assert_eq!(served.load(Ordering::Relaxed), 120);
        assert_eq!(pool.available(), pool.size);
    }

    #[test]
    fn the_wait_for_an_item_is_bounded() {
        let pool = Pool::with_wait_limit(vec![()], Duration::from_millis(50));
        let r = pool.with(|_| pool.with(|_| Ok(())));
        match r {
            Err(LearnedError::Inference(m)) => assert!(m.contains("no free"), "{m}"),
            other => panic!("{other:?}"),
        }
        assert_eq!(pool.available(), 1);
    }
}
