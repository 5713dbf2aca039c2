//! Test-only fault injection, for the fault tests of `tests/` against the real binary.
//!
//! Off unless the process was started with `FOCUSREG_TEST_FAULTS=1`; never set it in
//! production. When on:
//!
//! * a registration for a model id starting with [`PANIC_PREFIX`] runs a job on a worker that
//!   panics (the request must get INTERNAL / 500, the worker must go on serving others);
//! * a registration for a model id starting with [`ORT_PANIC_PREFIX`] makes the next ONNX
//!   Runtime session call panic while it holds its session (the session must come back to its
//!   pool: later requests, more than there are sessions, must all be served);
//! * every model preparation first sleeps `FOCUSREG_TEST_PREPARE_DELAY_MS` milliseconds, so a
//!   test can kill the process while features are being computed.

use std::sync::OnceLock;
use std::time::Duration;

/// Model ids that make a registration panic on its worker (test faults only).
pub const PANIC_PREFIX: &str = "fault-panic-";
/// Model ids that make the registration's first network call panic (test faults only).
pub const ORT_PANIC_PREFIX: &str = "fault-ort-panic-";

struct Faults {
    enabled: bool,
    prepare_delay: Duration,
}

fn faults() -> &'static Faults {
    static F: OnceLock<Faults> = OnceLock::new();
    F.get_or_init(|| {
        let enabled = std::env::var("FOCUSREG_TEST_FAULTS").is_ok_and(|v| v == "1");
        let prepare_delay = std::env::var("FOCUSREG_TEST_PREPARE_DELAY_MS")
            .ok()
            .and_then(|v| v.parse().ok())
            .map_or(Duration::ZERO, Duration::from_millis);
        if enabled {
            tracing::warn!("FOCUSREG_TEST_FAULTS=1: test-only fault injection is ON");
        }
        Faults { enabled, prepare_delay }
    })
}

/// Whether fault injection is on (logs a warning the first time it is asked and is on).
pub fn enabled() -> bool {
    faults().enabled
}

/// Whether a registration for `model_id` must panic on its worker.
pub fn panic_requested(model_id: &str) -> bool {
    enabled() && model_id.starts_with(PANIC_PREFIX)
}

/// Whether a registration for `model_id` must make its first network call panic.
pub fn ort_panic_requested(model_id: &str) -> bool {
    enabled() && model_id.starts_with(ORT_PANIC_PREFIX)
}

/// The injected delay before a model preparation.
pub fn prepare_delay() -> Duration {
    if enabled() { faults().prepare_delay } else { Duration::ZERO }
}
