//! Counter-based randomness (docs/model.md section 6, "All randomness ...").
//!
//! Every draw is a pure function of `(seed, purpose, a, b, counter)`. The coordinates are folded
//! into one 64-bit key by SplitMix64's mixing function (each fold is a bijection of the running
//! key, so distinct coordinates give distinct keys up to 64-bit collisions), and the draws at a
//! coordinate are the SplitMix64 sequence from that key: SplitMix64 is itself counter-based (its
//! n-th output is a fixed hash of `key + n * gamma`) and passes BigCrush. Nothing is carried from
//! one coordinate to the next, so a result cannot depend on thread count, process layout or
//! message arrival order. A caller that draws from one stream at every tick may keep its key
//! ([`Stream`], the fold of `(seed, purpose, a, b)`) and fold in only the counter: the same keys,
//! so the same draws. (ChaCha8 was measured too: at one key per agent and tick, its four-block
//! refill cost a fifth of the whole agent-step.)
//!
//! Normals come from the ziggurat of `ziggurat.rs`; it may take a variable number of draws, all
//! from the same coordinate, so this changes nothing to the determinism.

use rand_core::{RngCore, SeedableRng};
use rand_xoshiro::SplitMix64;

use crate::ziggurat;

/// What a draw is for; part of the key, so two purposes never share a stream.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Purpose {
    /// Initial positions and courses; `a` = agent, counter = attempt.
    Init = 1,
    /// Decision noises n_phi, n_v, n_z; `a` = agent, counter = control tick.
    Noise = 2,
    /// GPS noise on observed positions; `a` = agent, counter = control tick.
    Gps = 3,
    /// Wind gusts; `a` = agent, counter = physics step.
    Wind = 4,
    /// Bernoulli loss; `(a, b)` = (sender, receiver), counter = sequence number.
    Loss = 5,
    /// Latency jitter; `(a, b)` = (sender, receiver), counter = sequence number.
    Jitter = 6,
    /// Gilbert-Elliott channel transitions and losses; link ids, counter = sequence number.
    GilbertElliott = 7,
}

/// One SplitMix64 output from `x`: the mixing step used to fold coordinates into the key.
#[inline]
fn fold(key: u64, x: u64) -> u64 {
    SplitMix64::seed_from_u64(key ^ x).next_u64()
}

/// The draws at one `(seed, purpose, a, b, counter)` coordinate.
pub struct Draws {
    rng: SplitMix64,
}

/// One stream of draws, `(seed, purpose, a, b)`, whose counter picks the draws: what
/// [`Draws::at`] computes first, kept by a caller that draws from the same stream at every tick.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Stream(u64);

impl Stream {
    #[inline]
    pub fn of(seed: u64, purpose: Purpose, a: u32, b: u32) -> Self {
        Stream(fold(
            fold(seed, purpose as u64),
            ((a as u64) << 32) | b as u64,
        ))
    }

    /// The draws at `counter`: [`Draws::at`] of this stream's coordinates.
    #[inline]
    pub fn at(self, counter: u64) -> Draws {
        Draws {
            rng: SplitMix64::seed_from_u64(fold(self.0, counter)),
        }
    }
}

impl Draws {
    #[inline]
    pub fn at(seed: u64, purpose: Purpose, a: u32, b: u32, counter: u64) -> Self {
        Stream::of(seed, purpose, a, b).at(counter)
    }

    /// Uniform in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// A standard normal.
    #[inline]
    pub fn normal(&mut self) -> f64 {
        ziggurat::standard_normal(&mut self.rng)
    }

    /// Three standard normals (a 3-vector of noise).
    #[inline(always)]
    pub fn normal3(&mut self) -> [f64; 3] {
        self.normal3_from(&ziggurat::TABLES)
    }

    /// [`Draws::normal3`] with the ziggurat's tables at hand, for a caller that draws for many
    /// coordinates at once (each access to [`ziggurat::TABLES`] checks that they are computed).
    #[inline(always)]
    pub fn normal3_from(&mut self, t: &ziggurat::Tables) -> [f64; 3] {
        let mut next = || ziggurat::standard_normal_from(t, &mut self.rng);
        [next(), next(), next()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_coordinate_gives_same_draws() {
        let a: Vec<f64> = (0..5).map(|_| 0.0).collect();
        let mut d1 = Draws::at(7, Purpose::Noise, 3, 0, 11);
        let mut d2 = Draws::at(7, Purpose::Noise, 3, 0, 11);
        for _ in &a {
            assert_eq!(d1.uniform().to_bits(), d2.uniform().to_bits());
        }
    }

    #[test]
    fn coordinates_are_independent_streams() {
        let base = Draws::at(7, Purpose::Noise, 3, 0, 11).uniform();
        assert_ne!(base, Draws::at(8, Purpose::Noise, 3, 0, 11).uniform());
        assert_ne!(base, Draws::at(7, Purpose::Gps, 3, 0, 11).uniform());
        assert_ne!(base, Draws::at(7, Purpose::Noise, 4, 0, 11).uniform());
        assert_ne!(base, Draws::at(7, Purpose::Noise, 3, 1, 11).uniform());
        assert_ne!(base, Draws::at(7, Purpose::Noise, 3, 0, 12).uniform());
    }

    #[test]
    fn normal_draws_have_unit_variance() {
        let n = 20_000u64;
        let (mut s, mut s2) = (0.0, 0.0);
        for c in 0..n {
            let x = Draws::at(1, Purpose::Noise, 0, 0, c).normal();
            s += x;
            s2 += x * x;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.03, "mean {mean}");
        assert!((var - 1.0).abs() < 0.05, "var {var}");
    }

    #[test]
    fn neighbouring_coordinates_are_uncorrelated() {
        // Adjacent ticks of one agent, and adjacent agents at one tick, must not be correlated.
        let n = 20_000u64;
        let (mut sxy, mut sxz) = (0.0, 0.0);
        for c in 0..n {
            let x = Draws::at(5, Purpose::Noise, 1, 0, c).normal();
            let y = Draws::at(5, Purpose::Noise, 1, 0, c + 1).normal();
            let z = Draws::at(5, Purpose::Noise, 2, 0, c).normal();
            sxy += x * y;
            sxz += x * z;
        }
        assert!((sxy / n as f64).abs() < 0.03);
        assert!((sxz / n as f64).abs() < 0.03);
    }

    #[test]
    fn uniform_is_in_unit_interval() {
        let mut d = Draws::at(3, Purpose::Loss, 1, 2, 3);
        for _ in 0..32 {
            let u = d.uniform();
            assert!((0.0..1.0).contains(&u));
        }
    }
}
