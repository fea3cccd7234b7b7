//! Counter-based randomness (MODEL.md section 6, "All randomness ...").
//!
//! Every draw is a pure function of `(seed, purpose, a, b, counter)`: the ChaCha8 stream cipher is
//! keyed by `(seed, purpose)`, its 64-bit stream id holds the agent or link ids `(a, b)` and its block
//! position the tick or sequence number. Nothing is carried from one draw to the next, so a result
//! cannot depend on thread count, process layout or message arrival order.

use rand_chacha::rand_core::{RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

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

/// Words of ChaCha output reserved per counter value: 4 blocks of 16 words, i.e. 32 f64 draws.
const WORDS_PER_COUNTER: u128 = 64;

/// A short sequence of draws at one `(seed, purpose, a, b, counter)` coordinate.
pub struct Draws {
    rng: ChaCha8Rng,
}

impl Draws {
    /// The draws at this coordinate. At most 32 values may be taken from one coordinate.
    pub fn at(seed: u64, purpose: Purpose, a: u32, b: u32, counter: u64) -> Self {
        let mut key = [0u8; 32];
        key[..8].copy_from_slice(&seed.to_le_bytes());
        key[8..16].copy_from_slice(&(purpose as u64).to_le_bytes());
        let mut rng = ChaCha8Rng::from_seed(key);
        rng.set_stream(((a as u64) << 32) | b as u64);
        rng.set_word_pos(counter as u128 * WORDS_PER_COUNTER);
        Draws { rng }
    }

    /// Uniform in [0, 1) with 53 random bits.
    #[inline]
    pub fn uniform(&mut self) -> f64 {
        (self.rng.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Standard normal by Box-Muller (one value per pair of uniforms, so the count of draws per
    /// value is fixed and easy to reason about).
    #[inline]
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // in (0, 1]: ln is finite
        let u2 = self.uniform();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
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
    fn uniform_is_in_unit_interval() {
        let mut d = Draws::at(3, Purpose::Loss, 1, 2, 3);
        for _ in 0..32 {
            let u = d.uniform();
            assert!((0.0..1.0).contains(&u));
        }
    }
}
