//! The deadline of a request, carried down into the stages so that work nobody will read is
//! abandoned between stages and inside long loops, not only before it is queued.
//!
//! The lowest layer: every module may use it. `Deadline::NONE` never expires (the CLI, bench
//! runs and tests that time nothing).

use std::time::{Duration, Instant};

/// When a request's answer stops being useful.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Deadline(Option<Instant>);

/// The deadline passed: stop, nobody reads the result.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
#[error("the request's deadline passed")]
pub struct Expired;

impl Deadline {
    /// Never expires.
    pub const NONE: Deadline = Deadline(None);

    pub fn at(t: Instant) -> Self {
        Self(Some(t))
    }

    pub fn after(d: Duration) -> Self {
        Self(Instant::now().checked_add(d))
    }

    pub fn instant(&self) -> Option<Instant> {
        self.0
    }

    pub fn expired(&self) -> bool {
        self.0.is_some_and(|t| Instant::now() >= t)
    }

    /// `Err(Expired)` once the deadline has passed; cheap enough for a loop (one clock read).
    pub fn check(&self) -> Result<(), Expired> {
        if self.expired() { Err(Expired) } else { Ok(()) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn none_never_expires_and_a_past_instant_has() {
        assert!(Deadline::NONE.check().is_ok());
        assert_eq!(Deadline::at(Instant::now() - Duration::from_millis(1)).check(), Err(Expired));
        assert!(Deadline::after(Duration::from_secs(60)).check().is_ok());
    }
}
