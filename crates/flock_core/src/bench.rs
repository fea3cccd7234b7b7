//! Micro-benchmarks that `flockz bench` reports, measured in Rust so that no binding overhead is
//! counted: the cost of one pair interaction inside the decision function and the agent-steps
//! per second of the batch engine, each for the fast pair path and for the straightforward one
//! (`PairPath::Reference`), and for runs side by side (`run_lanes.rs`), so that a speed-up is a
//! ratio of two figures of the same run.

use std::time::Instant;

use nalgebra::Vector3;

use crate::decision::{decide_all_with, decide_with, Decision, PairPath};
use crate::engine::{simulate_side_by_side, simulate_with, RunOptions};
use crate::geometry::Kinematics;
use crate::neighbors::TopK;
use crate::params::Params;
use crate::rng::{Draws, Purpose};
use crate::run_lanes::RUNS;
use crate::scenario::Scenario;

/// Nanoseconds per pair interaction (fast path) for a swarm of `n` agents where every agent
/// considers all `n - 1` others (full knowledge, k = 2), averaged over `reps` decisions of every
/// agent.
pub fn pair_interaction_ns(n: usize, reps: usize, seed: u64) -> f64 {
    pair_interaction_ns_with(PairPath::Fast, n, reps, seed)
}

/// `n` agents at random in a square of side `2 sqrt(n)` m, 9-11 m high, 1 m/s at random courses.
fn bench_swarm(n: usize, seed: u64) -> Vec<Kinematics> {
    let spread = (n as f64).sqrt() * 2.0;
    (0..n as u32)
        .map(|i| {
            let mut d = Draws::at(seed, Purpose::Init, i, 0, 0);
            let pos = Vector3::new(
                spread * d.uniform(),
                spread * d.uniform(),
                9.0 + 2.0 * d.uniform(),
            );
            let a = std::f64::consts::TAU * d.uniform();
            Kinematics::new(i, pos, Vector3::new(libm::cos(a), libm::sin(a), 0.0), a)
        })
        .collect()
}

/// The benchmarks' parameters as the compiler cannot know them. Where a binary's only decisions
/// are a benchmark's (the examples), link-time optimisation would otherwise fold the constant
/// parameters into the decision it times (the reciprocals of the length scales among them), and
/// time a decision no caller makes (docs/engine.md, "The host's states").
fn opaque(p: Params) -> Params {
    std::hint::black_box(p)
}

/// [`pair_interaction_ns`] of the straightforward pair path, on the same swarm.
pub fn pair_interaction_ns_reference(n: usize, reps: usize, seed: u64) -> f64 {
    pair_interaction_ns_with(PairPath::Reference, n, reps, seed)
}

/// [`pair_interaction_ns`] through either path.
pub fn pair_interaction_ns_with(path: PairPath, n: usize, reps: usize, seed: u64) -> f64 {
    let p = opaque(Params {
        arena: false,
        ..Params::default()
    });
    let agents = bench_swarm(n, seed);
    let mut top = TopK::new(p.k);
    let start = Instant::now();
    for r in 0..reps {
        for own in &agents {
            let noise = [r as f64 * 1e-12, 0.0, 0.0];
            // The whole decision is kept: with only a part of it read, the compiler may leave
            // out what that part does not need (the vertical terms, once `decide` is inlined).
            std::hint::black_box(decide_with(path, own, &agents, &[], noise, &p, &mut top));
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    elapsed * 1e9 / (reps * n * (n - 1)) as f64
}

/// Nanoseconds per directed pair interaction of the whole-swarm decision (`decide_all`, what
/// the batch engine runs each tick when links are perfect: each unordered pair's shared part is
/// computed once for both directions) on the swarm of [`pair_interaction_ns`], through either
/// path, averaged over `reps` decisions of the swarm.
pub fn swarm_pair_ns_with(path: PairPath, n: usize, reps: usize, seed: u64) -> f64 {
    let p = opaque(Params {
        arena: false,
        ..Params::default()
    });
    let agents = bench_swarm(n, seed);
    let mut tops = vec![TopK::new(p.k); n];
    let mut out = vec![Decision::default(); n];
    let mut noises = vec![[0.0; 3]; n];
    let start = Instant::now();
    for r in 0..reps {
        noises[0][0] = r as f64 * 1e-12;
        decide_all_with(path, &agents, &[], &noises, &p, &mut tops, &mut out);
        std::hint::black_box(&mut out);
    }
    let elapsed = start.elapsed().as_secs_f64();
    elapsed * 1e9 / (reps * n * (n - 1)) as f64
}

/// The workload of the agent-steps figure: `n` agents, k = 2, control and physics at 20 Hz
/// (`dt_c = h = T_share = 0.05 s`), no arena, paper-sim otherwise, `duration` seconds.
pub fn agent_steps_scenario(n: usize, duration: f64) -> Scenario {
    Scenario::steady(
        n,
        duration,
        Params {
            arena: false,
            dt_c: 0.05,
            h: 0.05,
            t_share: 0.05,
            ..Params::default()
        },
    )
}

/// Agent-steps (one agent, one control tick) per second of one batch run of
/// [`agent_steps_scenario`] on the calling thread, through the given pair path; only the
/// summary is kept, as in a sweep.
pub fn agent_steps_per_s(path: PairPath, n: usize, duration: f64, seed: u64) -> f64 {
    let sc = agent_steps_scenario(n, duration);
    let steps = n as f64 * sc.ticks() as f64;
    let opts = RunOptions {
        states: false,
        metrics: false,
        ..RunOptions::default()
    };
    let start = Instant::now();
    let run = simulate_with(&sc, seed, opts, path).expect("the bench scenario is valid");
    let elapsed = start.elapsed().as_secs_f64();
    std::hint::black_box(run.summary.mean_p);
    steps / elapsed
}

/// Agent-steps per second of [`RUNS`] runs of [`agent_steps_scenario`] side by side on the
/// calling thread (seeds `seed` to `seed + RUNS - 1`), as a sweep runs them; only the summaries
/// are kept.
pub fn agent_steps_side_by_side_per_s(n: usize, duration: f64, seed: u64) -> f64 {
    let sc = agent_steps_scenario(n, duration);
    let steps = (RUNS * n) as f64 * sc.ticks() as f64;
    let opts = RunOptions {
        states: false,
        metrics: false,
        ..RunOptions::default()
    };
    let start = Instant::now();
    let runs = simulate_side_by_side(std::array::from_fn(|r| (&sc, seed + r as u64)), opts);
    let elapsed = start.elapsed().as_secs_f64();
    for run in runs {
        std::hint::black_box(run.expect("the bench scenario is valid").summary.mean_p);
    }
    steps / elapsed
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pair_cost_is_positive_and_finite() {
        for path in [PairPath::Fast, PairPath::Reference] {
            let ns = pair_interaction_ns_with(path, 10, 10, 1);
            assert!(ns.is_finite() && ns > 0.0);
        }
    }

    #[test]
    fn agent_steps_rate_is_positive_and_finite() {
        for path in [PairPath::Fast, PairPath::Reference] {
            let rate = agent_steps_per_s(path, 4, 2.0, 1);
            assert!(rate.is_finite() && rate > 0.0);
        }
        let rate = agent_steps_side_by_side_per_s(4, 2.0, 1);
        assert!(rate.is_finite() && rate > 0.0);
    }
}
