//! The fast and the straightforward pair paths side by side, interleaved in one run, best of
//! `repeats`: ns per pair interaction (N = 10, 20, 100, 1000) and agent-steps per second on one
//! core (N = 10, 20 Hz, no arena); then the fast path's figures (and, up to 32 agents, ns per
//! agent-step of four runs side by side) in each compiled copy of its lane loops that this CPU
//! runs (`pair_lanes::Simd`) and in the default choice (`Simd::for_length`), interleaved in short
//! rounds, best of many.
//! `pair_bench [repeats] [duration] [sizes, e.g. 10,100]`.

use flock_core::bench::{
    agent_steps_per_s, agent_steps_side_by_side_per_s, pair_interaction_ns_with, swarm_pair_ns_with,
};
use flock_core::pair_lanes::Simd;
use flock_core::run_lanes::{use_simd_on_this_thread, MAX_AGENTS};
use flock_core::PairPath;

fn main() {
    let mut args = std::env::args().skip(1);
    let repeats: usize = args.next().map_or(5, |a| a.parse().expect("repeats"));
    let duration: f64 = args.next().map_or(1000.0, |a| a.parse().expect("duration"));
    let paths = [PairPath::Reference, PairPath::Fast];
    let sizes: Vec<usize> = match args.next() {
        Some(list) => list.split(',').map(|n| n.parse().expect("sizes")).collect(),
        None => vec![10, 20, 100, 1000],
    };
    // The best (lowest) ns per pair of each path, the paths interleaved `repeats` times.
    let best_of = |f: fn(PairPath, usize, usize, u64) -> f64, n: usize, reps: usize| {
        let mut best = [f64::INFINITY; 2];
        for _ in 0..repeats {
            for (b, path) in best.iter_mut().zip(paths) {
                *b = b.min(f(path, n, reps, 1));
            }
        }
        best
    };
    for &n in &sizes {
        let reps = (2_000_000 / (n * n)).max(3);
        for (label, f) in [
            (
                format!("pair interaction, N={n:<5}"),
                pair_interaction_ns_with as fn(PairPath, usize, usize, u64) -> f64,
            ),
            (
                "  in the swarm's decision    ".to_string(),
                swarm_pair_ns_with,
            ),
        ] {
            let best = best_of(f, n, reps);
            println!(
                "{label} reference {:7.2} ns  fast {:7.2} ns  ratio {:5.2}",
                best[0],
                best[1],
                best[0] / best[1]
            );
        }
    }
    // Each copy of the lane loops, in rounds short enough that a noisy neighbour disturbs
    // the copies alike; the best of 10 * repeats rounds.
    // `None`: the engine's own choice, by the CPU and the loop's length (`Simd::for_length`).
    let copies: Vec<Option<Simd>> = std::iter::once(None)
        .chain(Simd::available().into_iter().map(Some))
        .collect();
    for &n in &sizes {
        let reps = (100_000 / (n * n)).max(2);
        let mut best = vec![[f64::INFINITY; 4]; copies.len()];
        for _ in 0..10 * repeats {
            for (b, &simd) in best.iter_mut().zip(&copies) {
                use_simd_on_this_thread(simd);
                b[0] = b[0].min(pair_interaction_ns_with(PairPath::Fast, n, reps, 1));
                b[1] = b[1].min(swarm_pair_ns_with(PairPath::Fast, n, reps, 1));
                if n == 10 {
                    b[2] = b[2].min(1e9 / agent_steps_per_s(PairPath::Fast, n, 10.0, 1));
                }
                if n <= MAX_AGENTS {
                    b[3] = b[3].min(1e9 / agent_steps_side_by_side_per_s(n, 10.0, 1));
                }
            }
        }
        use_simd_on_this_thread(None);
        for (b, simd) in best.iter().zip(&copies) {
            let name = simd.map_or("default".to_string(), |s| format!("{s:?}"));
            print!(
                "copy {name:<8}, N={n:<5}: pair {:6.2} ns, in the swarm's decision {:6.2} ns",
                b[0], b[1]
            );
            if n == 10 {
                print!(", agent-step {:6.1} ns", b[2]);
            }
            if n <= MAX_AGENTS {
                print!(", side by side {:6.1} ns", b[3]);
            }
            println!();
        }
    }
    let mut best = [0.0f64; 2];
    for _ in 0..repeats {
        for (b, path) in best.iter_mut().zip(paths) {
            *b = b.max(agent_steps_per_s(path, 10, duration, 1));
        }
    }
    println!(
        "agent-steps/s, N=10, 20 Hz, no arena, 1 core: reference {:.3e}  fast {:.3e}  ratio {:.2}",
        best[0],
        best[1],
        best[1] / best[0]
    );
}
