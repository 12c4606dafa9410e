//! Memory does not grow with the number of steps: a run of any length streams its records
//! instead of keeping them. Measured with a counting allocator (the live heap's peak).

use std::alloc::{GlobalAlloc, Layout, System};
use std::ops::ControlFlow;
use std::sync::atomic::{AtomicUsize, Ordering};

struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call goes to the system allocator with the same arguments; counting touches
// no memory it hands out.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let live = LIVE.fetch_add(layout.size(), Ordering::Relaxed) + layout.size();
        PEAK.fetch_max(live, Ordering::Relaxed);
        // SAFETY: the caller's `layout` is passed on as it came.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Ordering::Relaxed);
        // SAFETY: `ptr` came from `alloc` with this `layout`, that is from the system allocator.
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// The live heap's peak above where it stood, during a streamed run of `steps` steps.
fn peak_during(pattern: proto::Pattern, steps: u64) -> usize {
    let s = proto::Scenario::load("paper_kmax", &[format!("steps={steps}").parse().unwrap()]).unwrap();
    let before = LIVE.load(Ordering::Relaxed);
    PEAK.store(before, Ordering::Relaxed);
    let mut events = 0;
    let end = sim::simulate::simulate_with(&s, pattern, |r| {
        events += u64::from(r.event);
        ControlFlow::Continue(())
    });
    assert_eq!((end.steps, end.divergence), (steps, None));
    assert!(events > 1);
    PEAK.load(Ordering::Relaxed) - before
}

#[test]
fn a_ten_times_longer_run_needs_no_more_memory() {
    for pattern in [proto::Pattern::Networked, proto::Pattern::Centralized] {
        let short = peak_during(pattern, 2_000);
        let long = peak_during(pattern, 20_000);
        // Kept, the 18,000 more records would take over 2 MB (a record holds 5 vectors).
        assert!(long < short + 64 * 1024, "{pattern}: peak {short} B over 2000 steps, {long} B over 20000");
    }
}
