//! What the env step allocates. Our part of a control step (PD torques,
//! observation, reward, fall rule) allocates nothing; rapier 0.36.1 itself
//! allocates once per physics step on flat (its solver's `StageSync`, 64
//! bytes), and parry more on the height field (contact manifolds), which
//! no setting of ours changes. This binary counts the allocations made on
//! the test's own thread with a counting global allocator.

use agmr_repro::env::{EnvBuilder, EnvConfig, ACT_DIM};
use agmr_repro::seed::SeedKey;
use agmr_repro::terrain::TerrainKind;
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

struct Counting;

thread_local! {
    static ALLOCS: Cell<u64> = const { Cell::new(0) };
}

// SAFETY: every call is forwarded to the system allocator unchanged; the
// count is a const-initialised thread-local, which does not allocate.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCS.with(|n| n.set(n.get() + 1));
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, size: usize) -> *mut u8 {
        ALLOCS.with(|n| n.set(n.get() + 1));
        unsafe { System.realloc(ptr, layout, size) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

fn allocs() -> u64 {
    ALLOCS.with(Cell::get)
}

#[test]
fn a_standing_control_step_allocates_only_inside_rapiers_solver() {
    let config = EnvConfig::default();
    let mut env = EnvBuilder::new(TerrainKind::Flat, &SeedKey::root(1)).config(config.clone()).build();
    env.reset(3);
    // Standing on zero action: the contacts stay, so rapier makes no new
    // contact manifolds, and what is left is its solver's and ours.
    let action = [0.0f32; ACT_DIM];
    for _ in 0..50 {
        env.step(&action).unwrap();
    }
    let (before, steps) = (allocs(), 100u64);
    for t in 0..steps {
        let s = env.step(&action).unwrap();
        assert!(!s.done, "the robot fell at step {t}; the count would include a reset");
    }
    let made = allocs() - before;
    // One `StageSync` per physics step: rapier's, not ours.
    let rapiers = steps * u64::from(config.substeps);
    assert_eq!(made, rapiers, "{steps} control steps made {made} allocations, rapier's solver {rapiers}");
}
