//! Fixed workloads for profilers (`perf record`, `valgrind --tool=callgrind`), without Python:
//! `profile_run bench` (N = 10, 20 Hz, no arena), `profile_run paper` (paper-sim, 2 Hz control,
//! 20 Hz physics, arena), `profile_run intruder` (paper-sim with an intruder approaching every
//! 100 s from t = 60 s, as in the campaign's intruder job, `t_pause` = 70 s), `profile_run
//! phase20` (paper-sim without arena at N = 20, as the campaign's second phase diagram),
//! `profile_run comms` (paper-sim through imperfect links, L0 = 0.2 s and Bernoulli loss 0.1, as
//! a point of `flockz study comms`: every agent's brain, its receiver and its own decision),
//! `profile_run range` (N = 1000 at R_comm = 5 m), `profile_run decide` (one agent's decision
//! with full knowledge, `flockz bench`'s pair interaction, among N = 10 or the N given third). A
//! second argument repeats the run that many times, for a profile with enough samples; for the
//! workloads but `decide` a third, `reference`, runs the straightforward pair path instead of the
//! fast one, and `side` runs the repeats after the first four at a time side by side
//! (`run_lanes.rs`). It prints the last run's mean polarization in full (equal text, equal
//! bits), so that two builds can be compared.

use flock_core::bench::{agent_steps_scenario, pair_interaction_ns};
use flock_core::engine::simulate_side_by_side;
use flock_core::run_lanes::RUNS;
use flock_core::scenario::IntruderPlan;
use flock_core::{simulate_with, LossModel, PairPath, Params, RunOptions, Scenario};

fn main() {
    let which = std::env::args().nth(1).unwrap_or_else(|| "bench".into());
    if which == "decide" {
        let repeats: usize = std::env::args()
            .nth(2)
            .map_or(1, |r| r.parse().expect("repeats"));
        let n: usize = std::env::args()
            .nth(3)
            .map_or(10, |n| n.parse().expect("agents"));
        let ns = pair_interaction_ns(n, 1_000_000 * repeats / n, 1);
        println!("decide: {ns:.2} ns per pair interaction at N = {n}");
        return;
    }
    let (n, duration, p) = match which.as_str() {
        "paper" => (10, 3000.0, Params::default()),
        "intruder" => (
            10,
            3060.0,
            Params {
                t_pause: 70.0,
                ..Params::default()
            },
        ),
        "comms" => (
            10,
            3000.0,
            Params {
                l0: 0.2,
                p_loss: 0.1,
                loss_model: LossModel::Bernoulli,
                ..Params::default()
            },
        ),
        "phase20" => (
            20,
            3000.0,
            Params {
                arena: false,
                r_init: 5.0,
                ..Params::default()
            },
        ),
        "range" => (
            1000,
            10.0,
            Params {
                arena: false,
                dt_c: 0.05,
                h: 0.05,
                t_share: 0.05,
                r_comm: Some(5.0),
                r_init: 38.0,
                ..Params::default()
            },
        ),
        // `flockz bench`'s agent-steps workload, for 2000 s.
        _ => (10, 2000.0, agent_steps_scenario(10, 2000.0).params),
    };
    let ticks = (duration / p.dt_c).round();
    let mut sc = Scenario::steady(n, duration, p);
    if which == "intruder" {
        sc.intruder = Some(IntruderPlan {
            start: 60.0,
            attack_angles: vec![0.0],
            approaches: 30,
        });
    }
    let start = std::time::Instant::now();
    let opts = RunOptions {
        states: false,
        metrics: false,
        ..RunOptions::default()
    };
    let repeats: u64 = std::env::args()
        .nth(2)
        .map_or(1, |r| r.parse().expect("repeats"));
    let third = std::env::args().nth(3);
    let side = third.as_deref() == Some("side");
    let path = match third.as_deref() {
        None | Some("fast") | Some("side") => PairPath::Fast,
        Some("reference") => PairPath::Reference,
        Some(other) => panic!("pair path {other:?}: fast, reference or side"),
    };
    let mut run = simulate_with(&sc, 1, opts, path).expect("valid scenario");
    let mut seed = 2;
    while seed <= repeats {
        if side && seed + RUNS as u64 - 1 <= repeats {
            let s = seed;
            let runs = simulate_side_by_side(std::array::from_fn(|r| (&sc, s + r as u64)), opts);
            run = runs.into_iter().last().unwrap().expect("valid scenario");
            seed += RUNS as u64;
        } else {
            run = simulate_with(&sc, seed, opts, path).expect("valid scenario");
            seed += 1;
        }
    }
    let dt = start.elapsed().as_secs_f64() / repeats as f64;
    println!(
        "{which} ({path:?}): mean P {:?}; {:.3e} agent-ticks/s; {:.1} ms per 300 s",
        run.summary.mean_p,
        n as f64 * ticks / dt,
        dt * 1e3 * 300.0 / duration
    );
}
