//! What an iteration on two threads allocates, counted on every thread (the solver's pool
//! included): as for one thread (`allocation_free`) no per-stage storage, only the lists of its
//! tasks and rayon's spawned tasks, as many for 48 stages as for 12. The only test of its binary,
//! so that no other test allocates while it counts.

mod common;
mod counting;

use counting::{allocations_everywhere, assert_per_stage_free, per_iteration};

#[test]
fn two_thread_iterations_allocate_no_per_stage_storage() {
    // The counter sees another thread's allocation (otherwise the bounds below would hold
    // trivially).
    let other = allocations_everywhere(|| {
        std::thread::scope(|s| {
            s.spawn(|| drop(std::hint::black_box(vec![1.0f64; 100])));
        })
    });
    assert!(other >= 1, "{other} allocations counted");
    let count: fn(&mut dyn FnMut()) -> usize = |f| allocations_everywhere(f);
    let (short, long) = (per_iteration(12, 2, count), per_iteration(48, 2, count));
    assert_per_stage_free(&short, &long, 16);
}
