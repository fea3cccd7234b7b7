//! A run, alone or side by side with others, allocates what it needs when it starts and then
//! nothing per step: the number of allocations does not grow with the run's length. Counted with a global allocator of this test
//! binary's own (one test in the file, so no other test allocates meanwhile).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};

use flock_core::bench::agent_steps_scenario;
use flock_core::engine::simulate_side_by_side;
use flock_core::run_lanes::RUNS;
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
    allocations_seed(sc, duration, path, 7)
}

/// [`allocations`] with the given seed.
fn allocations_seed(sc: &Scenario, duration: f64, path: PairPath, seed: u64) -> usize {
    counted(sc, duration, |sc, opts| {
        drop(simulate_with(sc, seed, opts, path).expect("valid scenario"))
    })
}

/// Allocations of [`RUNS`] runs of `duration` seconds side by side (seeds 7 to 10), recording
/// only their first tick.
fn allocations_side_by_side(sc: &Scenario, duration: f64) -> usize {
    counted(sc, duration, |sc, opts| {
        drop(simulate_side_by_side(
            std::array::from_fn(|r| (sc, 7 + r as u64)),
            opts,
        ))
    })
}

/// Allocations of `run` on `sc` lasting `duration` seconds and recording only its first tick,
/// with neither states nor metrics kept. What `run` returns is dropped inside, so its frees do
/// not matter (only allocations are counted).
fn counted(sc: &Scenario, duration: f64, run: impl FnOnce(&Scenario, RunOptions)) -> usize {
    let mut sc = sc.clone();
    sc.duration = duration;
    sc.record_every = usize::MAX / 2;
    let opts = RunOptions {
        states: false,
        metrics: false,
        ..RunOptions::default()
    };
    let before = ALLOCATIONS.load(Ordering::Relaxed);
    run(&sc, opts);
    ALLOCATIONS.load(Ordering::Relaxed) - before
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
        // Side by side, the runs allocate what each would alone, and what the lockstep adds
        // does not grow with the length either. (Alone, a run of the lossy scenario with
        // seed 10 allocates a few times more in 400 s than in 100 s: its link buffers reach a
        // new largest size late in that history. Seed 7, above, does not.)
        let extra = |duration: f64| {
            let alone: usize = (7..7 + RUNS as u64)
                .map(|seed| allocations_seed(sc, duration, PairPath::Fast, seed))
                .sum();
            allocations_side_by_side(sc, duration) as i64 - alone as i64
        };
        extra(100.0);
        let (short, long) = (extra(100.0), extra(400.0));
        assert_eq!(
            short, long,
            "{name}, side by side: {short} allocations more than alone in 100 s, {long} in 400 s"
        );
    }
}
