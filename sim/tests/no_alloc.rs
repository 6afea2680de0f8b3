//! `Performer::sample` does not allocate: a benchmark samples a 10-minute session at 200 Hz.
//! (Its own test binary; the counting allocator counts on the test's own thread only: the
//! harness's main thread may allocate meanwhile, which once made this test fail in CI.)

#![allow(clippy::unwrap_used, clippy::expect_used)]

use flextrack_sim::performer::Performer;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

struct Counting;

thread_local! {
    /// Set on the thread whose allocations are counted.
    static COUNTING: Cell<bool> = const { Cell::new(false) };
}
static ALLOCATIONS: AtomicU64 = AtomicU64::new(0);

fn counting() -> bool {
    COUNTING.try_with(Cell::get).unwrap_or(false)
}

// SAFETY: every call is passed on to the system allocator unchanged; only a counter is added.
#[allow(unsafe_code)]
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: the caller's contract is the system allocator's.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: as above.
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        if counting() {
            ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        }
        // SAFETY: as above.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn sampling_a_session_does_not_allocate() {
    let p = Performer::session(21, 3.0);
    let end = p.end().unwrap();
    let mut checksum = 0.0;
    COUNTING.with(|c| c.set(true));
    let mut t = 0.0;
    while t < end {
        let w = p.sample(t);
        checksum += w.pelvis_position.z + w.feet[0].toe.x;
        t += 0.005;
    }
    COUNTING.with(|c| c.set(false));
    assert!(checksum.is_finite());
    assert_eq!(ALLOCATIONS.load(Ordering::Relaxed), 0);
}
