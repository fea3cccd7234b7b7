//! The standard normal by the ziggurat method of Marsaglia and Tsang (2000), with the layer index
//! and the uniform taken from separate bits of one 64-bit draw (Doornik 2005).
//!
//! The density `f(x) = exp(-x^2 / 2)` is covered by 256 layers of equal area `V`: a base layer
//! (the rectangle under `f(R)` out to `R`, plus the tail beyond `R`) and 255 rectangles stacked
//! above it. A draw picks a layer and a point across it; inside the part of the rectangle that
//! lies wholly under the curve (about 99 % of draws) it is returned at once. Otherwise the wedge
//! between the rectangle and the curve is tested against `f`, or, in the base layer, a tail value
//! is drawn by Marsaglia's method.
//!
//! Why not `rand_distr`'s ziggurat: its wedge test and tail call the standard library's `exp` and
//! `ln`, which are the C library's, whose last bits depend on the CPU's extensions (glibc picks
//! its variant with or without FMA). Here every function is the `libm` crate's, so a draw gives
//! the same bits on every machine (docs/architecture.md, section 8). The tables are computed once,
//! with the same functions.

use std::sync::LazyLock;

use rand_core::RngCore;

/// Number of layers.
const LAYERS: usize = 256;
/// Where the tail starts, for 256 layers (Marsaglia and Tsang 2000).
pub const R: f64 = 3.654_152_885_361_009;
/// The area of each layer under the unnormalised density, for that `R`.
pub const V: f64 = 4.928_673_233_99e-3;

/// `f(x) = exp(-x^2 / 2)`, the unnormalised density.
#[inline]
fn density(x: f64) -> f64 {
    libm::exp(-0.5 * x * x)
}

/// The layers' right edges `x[0..=256]` (decreasing; `x[0] = V / f(R)` is the base layer's
/// equivalent width, tail included, `x[1] = R`, `x[256] = 0`) and the density there.
pub struct Tables {
    pub x: [f64; LAYERS + 1],
    pub f: [f64; LAYERS + 1],
}

fn tables() -> Tables {
    let mut x = [0.0; LAYERS + 1];
    x[0] = V / density(R);
    x[1] = R;
    for i in 2..LAYERS {
        // The layer between x[i] and x[i - 1] has area V: x[i - 1] (f(x[i]) - f(x[i - 1])) = V.
        x[i] = libm::sqrt(-2.0 * libm::log(V / x[i - 1] + density(x[i - 1])));
    }
    x[LAYERS] = 0.0;
    let mut f = [0.0; LAYERS + 1];
    for (fi, &xi) in f.iter_mut().zip(&x) {
        *fi = density(xi);
    }
    f[0] = density(R);
    Tables { x, f }
}

/// The tables, computed on first use.
pub static TABLES: LazyLock<Tables> = LazyLock::new(tables);

/// A uniform in (0, 1] from the 53 high bits of a draw (never 0, so that its logarithm is finite).
#[inline]
fn open_uniform(bits: u64) -> f64 {
    ((bits >> 11) + 1) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// One standard normal from `rng`: one 64-bit draw in the common case, more in the wedges and
/// the tail.
#[inline]
pub fn standard_normal<G: RngCore>(rng: &mut G) -> f64 {
    standard_normal_from(&TABLES, rng)
}

/// [`standard_normal`] with the tables at hand, for callers that draw several at once (each
/// access to [`TABLES`] checks that they are computed).
#[inline(always)]
pub fn standard_normal_from<G: RngCore>(t: &Tables, rng: &mut G) -> f64 {
    let (i, u, x) = point_in_layer(t, rng.next_u64());
    if x.abs() < t.x[i + 1] {
        return x;
    }
    beyond_the_layer(t, rng, i, u, x)
}

/// From one 64-bit draw: the layer `i` (the 8 low bits), `u` uniform in [-1, 1) (the 53 high
/// bits) and the point `x = u x_i` across the layer.
#[inline(always)]
fn point_in_layer(t: &Tables, bits: u64) -> (usize, f64, f64) {
    let i = (bits & 0xff) as usize;
    let u = ((bits >> 11) as f64 * (1.0 / (1u64 << 52) as f64)) - 1.0;
    (i, u, u * t.x[i])
}

/// The rest of [`standard_normal_from`] when the first draw falls outside its layer's box
/// (1.5 % of the draws): the base layer's tail, the wedge's test, else a new draw.
#[cold]
#[inline(never)]
fn beyond_the_layer<G: RngCore>(
    t: &Tables,
    rng: &mut G,
    mut i: usize,
    mut u: f64,
    mut x: f64,
) -> f64 {
    loop {
        if i == 0 {
            return tail(rng, u < 0.0);
        }
        let y = open_uniform(rng.next_u64());
        if t.f[i] + y * (t.f[i + 1] - t.f[i]) < density(x) {
            return x;
        }
        (i, u, x) = point_in_layer(t, rng.next_u64());
        if x.abs() < t.x[i + 1] {
            return x;
        }
    }
}

/// A draw from the tail beyond `R` (Marsaglia 1964), with the sign given.
#[cold]
fn tail<G: RngCore>(rng: &mut G, negative: bool) -> f64 {
    loop {
        let a = -libm::log(open_uniform(rng.next_u64())) / R;
        let b = -libm::log(open_uniform(rng.next_u64()));
        if b + b >= a * a {
            return if negative { -(R + a) } else { R + a };
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_core::SeedableRng;
    use rand_xoshiro::SplitMix64;

    /// The standard normal's distribution function, from `libm::erfc`.
    fn phi(x: f64) -> f64 {
        0.5 * libm::erfc(-x / std::f64::consts::SQRT_2)
    }

    #[test]
    fn every_layer_has_the_same_area_and_the_top_one_closes_at_the_mode() {
        let t = &*TABLES;
        // Base layer: the rectangle under f(R) out to R plus the tail beyond R.
        let tail = (1.0 - phi(R)) * (2.0 * std::f64::consts::PI).sqrt();
        assert!((R * t.f[0] + tail - V).abs() < 1e-9 * V, "base layer");
        for i in 1..LAYERS - 1 {
            let area = t.x[i] * (t.f[i + 1] - t.f[i]);
            assert!((area - V).abs() < 1e-9 * V, "layer {i}: {area}");
            assert!(t.x[i + 1] < t.x[i]);
        }
        // The top layer, from x[255] up to the mode, must have the area V too: that is what
        // makes R and V a pair.
        let top = t.x[LAYERS - 1] * (1.0 - t.f[LAYERS - 1]);
        assert!((top - V).abs() < 1e-6 * V, "top layer {top}");
        assert_eq!(t.x[LAYERS], 0.0);
        assert_eq!(t.f[LAYERS], 1.0);
    }

    #[test]
    fn draws_follow_the_standard_normal() {
        // Kolmogorov-Smirnov against the normal's distribution function, on 200 000 draws: the
        // statistic's 0.1 % critical value is 1.95 / sqrt(n).
        let n = 200_000usize;
        let mut rng = SplitMix64::seed_from_u64(42);
        let mut xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        xs.sort_by(f64::total_cmp);
        let mut d = 0.0f64;
        for (k, &x) in xs.iter().enumerate() {
            let c = phi(x);
            d = d
                .max((c - k as f64 / n as f64).abs())
                .max(((k + 1) as f64 / n as f64 - c).abs());
        }
        assert!(d < 1.95 / (n as f64).sqrt(), "KS statistic {d}");
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "mean {mean}");
        assert!((var - 1.0).abs() < 0.015, "variance {var}");
    }

    #[test]
    fn each_half_of_each_layers_wedge_gets_the_normals_share() {
        // A chi-square test of |x| over bins that split each layer's wedge [x[i+1], x[i]] in
        // halves, plus the tail: an error in the wedge test would move draws across a wedge.
        // 16 million draws; 511 degrees of freedom, so the statistic is 511 +- 32.
        let t = &*TABLES;
        let mut edges: Vec<f64> = Vec::new();
        for i in (1..LAYERS).rev() {
            edges.push(0.5 * (t.x[i + 1] + t.x[i]));
            edges.push(t.x[i]);
        }
        let mut counts = vec![0u64; edges.len() + 1];
        let n = 16_000_000u64;
        let mut rng = SplitMix64::seed_from_u64(11);
        for _ in 0..n {
            let a = standard_normal(&mut rng).abs();
            counts[edges.partition_point(|&e| e <= a)] += 1;
        }
        let mut chi2 = 0.0;
        let mut lower = 0.5;
        for (k, &c) in counts.iter().enumerate() {
            let upper = edges.get(k).map_or(1.0, |&e| phi(e));
            let expected = 2.0 * (upper - lower) * n as f64;
            chi2 += (c as f64 - expected).powi(2) / expected;
            lower = upper;
        }
        let dof = (counts.len() - 1) as f64;
        assert!(
            chi2 < dof + 6.0 * (2.0 * dof).sqrt(),
            "chi-square {chi2} for {dof} degrees of freedom"
        );
    }

    #[test]
    fn the_tail_is_drawn_as_often_as_the_normal_puts_there_and_on_both_sides() {
        // P(|X| > R) = 2.58e-4: over 4 million draws about 1034, standard deviation about 32.
        let n = 4_000_000usize;
        let mut rng = SplitMix64::seed_from_u64(7);
        let (mut above, mut below) = (0usize, 0usize);
        for _ in 0..n {
            let x = standard_normal(&mut rng);
            if x > R {
                above += 1;
            } else if x < -R {
                below += 1;
            }
        }
        let expected = 2.0 * (1.0 - phi(R)) * n as f64;
        let got = (above + below) as f64;
        assert!(
            (got - expected).abs() < 5.0 * expected.sqrt(),
            "{got} beyond R, expected {expected}"
        );
        assert!(above > 400 && below > 400, "{above} above, {below} below");
    }

    #[test]
    fn the_same_generator_state_gives_the_same_draws() {
        let mut a = SplitMix64::seed_from_u64(3);
        let mut b = SplitMix64::seed_from_u64(3);
        for _ in 0..10_000 {
            assert_eq!(
                standard_normal(&mut a).to_bits(),
                standard_normal(&mut b).to_bits()
            );
        }
    }

    /// The draw as one loop, Marsaglia and Tsang's: each round one box test, then the tail or
    /// the wedge's test. [`standard_normal_from`] takes the first box test inline and the rest
    /// out of line; the draws must be the same, wedges and tails included.
    fn as_one_loop<G: RngCore>(t: &Tables, rng: &mut G) -> f64 {
        loop {
            let bits = rng.next_u64();
            let i = (bits & 0xff) as usize;
            let u = ((bits >> 11) as f64 * (1.0 / (1u64 << 52) as f64)) - 1.0;
            let x = u * t.x[i];
            if x.abs() < t.x[i + 1] {
                return x;
            }
            if i == 0 {
                return tail(rng, u < 0.0);
            }
            let y = open_uniform(rng.next_u64());
            if t.f[i] + y * (t.f[i + 1] - t.f[i]) < density(x) {
                return x;
            }
        }
    }

    #[test]
    fn the_box_test_taken_inline_changes_no_draw() {
        let t = &*TABLES;
        let mut a = SplitMix64::seed_from_u64(11);
        let mut b = SplitMix64::seed_from_u64(11);
        let (mut beyond, mut base) = (0, 0);
        for _ in 0..400_000 {
            let (i, _, x) = point_in_layer(t, a.clone().next_u64());
            if x.abs() >= t.x[i + 1] {
                beyond += 1;
                base += usize::from(i == 0);
            }
            assert_eq!(
                standard_normal_from(t, &mut a).to_bits(),
                as_one_loop(t, &mut b).to_bits()
            );
        }
        assert_eq!(
            a.next_u64(),
            b.next_u64(),
            "the two consumed different draws"
        );
        // The comparison met draws beyond the boxes, in the wedges and in the base layer.
        assert!(
            beyond > 1000 && base > 50,
            "{beyond} beyond the boxes, {base} in the base layer"
        );
    }
}
