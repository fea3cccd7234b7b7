//! A run allocates what it needs when it starts and then nothing per step: the number of
//! allocations does not grow with the run's length. Counted with a global allocator of this test
//! binary's own (one test in the file, so no other test allocates meanwhile).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use flock_core::bench::agent_steps_scenario;
use flock_core::scenario::IntruderPlan;
use flock_core::{simulate_with, LossModel, PairPath, Params, RunOptions, Scenario};

struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

// SAFETY: every call is passed on to the system allocator unchanged; only a counter is added.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }

    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static COUNTING: Counting = Counting;

/// Allocations of one run of `duration` seconds, recording only its first tick.
fn allocations(sc: &Scenario, duration: f64, path: PairPath) -> usize {
    let mut sc = sc.clone();
    sc.duration = duration;
    sc.record_every = usize::MAX / 2;
    let opts = RunOptions {
        states: false,
        metrics: false,
        ..RunOptions::default()
    };
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    let run = simulate_with(&sc, 7, opts, path).expect("valid scenario");
    let after = ALLOCATIONS.load(Ordering::Relaxed);
    drop(run);
    after - before
}

#[test]
fn a_runs_allocations_do_not_grow_with_its_length() {
    let mut intruder = Scenario::steady(10, 0.0, Params::default());
    intruder.intruder = Some(IntruderPlan {
        start: 5.0,
        attack_angles: vec![0.0, 1.0],
        approaches: 0,
    });
    let cases = [
        ("N = 10, 20 Hz, no arena", agent_steps_scenario(10, 0.0)),
        (
            "N = 40: several blocks of pairs",
            agent_steps_scenario(40, 0.0),
        ),
        (
            "paper-sim, arena",
            Scenario::steady(10, 0.0, Params::default()),
        ),
        ("paper-sim with intruders", intruder),
        (
            "wind and GPS noise",
            Scenario::steady(
                10,
                0.0,
                Params {
                    sigma_wind: 0.3,
                    sigma_gps: 0.5,
                    ..Params::default()
                },
            ),
        ),
        (
            "lossy, late links and a finite range",
            Scenario::steady(
                10,
                0.0,
                Params {
                    loss_model: LossModel::Bernoulli,
                    p_loss: 0.2,
                    l0: 0.1,
                    jitter: 0.05,
                    r_comm: Some(20.0),
                    ..Params::default()
                },
            ),
        ),
    ];
    for (name, sc) in &cases {
        for path in [PairPath::Fast, PairPath::Reference] {
            // A first run warms this thread's scratch (the lanes grow to the swarm's size once).
            // Both runs go past T_skip (60 s), so both compute the metrics and the summary.
            allocations(sc, 100.0, path);
            let short = allocations(sc, 100.0, path);
            let long = allocations(sc, 400.0, path);
            assert_eq!(
                short, long,
                "{name}, {path:?}: {short} allocations in 100 s, {long} in 400 s"
            );
        }
    }
}
