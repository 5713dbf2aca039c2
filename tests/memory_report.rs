//! The heap counter that `focusreg bench` reports from: it sees a registration-sized
//! allocation and forgets it once freed (`memory::tests` checks it says nothing when it is
//! not the allocator).

use focusreg::memory::{CountingAllocator, FLUSH_BYTES, mark, peak_since};

#[global_allocator]
static ALLOCATOR: CountingAllocator = CountingAllocator;

#[test]
fn the_peak_since_a_mark_is_what_was_held_above_it() {
    let m = mark();
    let big = vec![1u8; 64 << 20];
    let grown: Vec<u64> = (0..1u64 << 20).collect(); // 8 MiB more, by reallocation
    let peak = peak_since(m).expect("the counting allocator is installed");
    // Exact to within what a thread holds back unreported.
    let slack = FLUSH_BYTES as usize;
    assert!(peak + slack >= (64 << 20) + (8 << 20), "peak {peak} bytes");
    assert!(peak < 100 << 20, "peak {peak} bytes counts more than was allocated");
    drop((big, grown));
    // Freed memory is no longer held: a new mark starts from what is left.
    let after = mark();
    let small = vec![0u8; 1 << 20];
    let p = peak_since(after).unwrap();
    assert!(((1 << 20) - slack..8 << 20).contains(&p), "peak after freeing {p} bytes");
    drop(small);
}
