//! Micro-benchmarks that `flockz bench` reports: the cost of one pair interaction inside the
//! decision function, measured in Rust so that no binding overhead is counted.

use std::time::Instant;

use nalgebra::Vector3;

use crate::decision::decide;
use crate::geometry::Kinematics;
use crate::neighbors::TopK;
use crate::params::Params;
use crate::rng::{Draws, Purpose};

/// Nanoseconds per pair interaction for a swarm of `n` agents where every agent considers all
/// `n - 1` others (full knowledge, k = 2), averaged over `reps` decisions of every agent.
pub fn pair_interaction_ns(n: usize, reps: usize, seed: u64) -> f64 {
    let p = Params {
        arena: false,
        ..Params::default()
    };
    let spread = (n as f64).sqrt() * 2.0;
    let agents: Vec<Kinematics> = (0..n as u32)
        .map(|i| {
            let mut d = Draws::at(seed, Purpose::Init, i, 0, 0);
            let pos = Vector3::new(
                spread * d.uniform(),
                spread * d.uniform(),
                9.0 + 2.0 * d.uniform(),
            );
            let a = std::f64::consts::TAU * d.uniform();
            Kinematics::new(i, pos, Vector3::new(a.cos(), a.sin(), 0.0), a)
        })
        .collect();
    let mut top = TopK::new(p.k);
    let mut sink = 0.0;
    let start = Instant::now();
    for r in 0..reps {
        for own in &agents {
            let noise = [r as f64 * 1e-12, 0.0, 0.0];
            sink += decide(own, &agents, &[], noise, &p, &mut top).omega;
        }
    }
    let elapsed = start.elapsed().as_secs_f64();
    std::hint::black_box(sink);
    elapsed * 1e9 / (reps * n * (n - 1)) as f64
}

#[cfg(test)]
mod tests {
    #[test]
    fn pair_cost_is_positive_and_finite() {
        let ns = super::pair_interaction_ns(10, 10, 1);
        assert!(ns.is_finite() && ns > 0.0);
    }
}
