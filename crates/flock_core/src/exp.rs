//! The engine's exponential: [`exp`], branch-free and table-free so that the lane loops of the
//! fast pair path (`pair_lanes.rs`) vectorise it, [`exp_nonpositive`], the same bits for the
//! pair terms' arguments, which are never positive, [`exp_nonpositive_each`], the same for a
//! pair's three arguments taken together step by step, and [`exp1`], the same function for one
//! argument elsewhere in the step. Within 1 ulp of the C library's on normal results, and the
//! same bits on every CPU (docs/engine.md, "Numerics and error bounds").

/// `e^x` in operations the compiler vectorises: no table, no branch, and in the AVX copies no
/// call (their fused multiply-adds are instructions there).
///
/// `x = k ln2 + r` with `k = round(x / ln2)` (Cody-Waite, `ln2` in two parts so that `k ln2_hi`
/// is exact), `|r| <= ln2 / 2`; `e^r` by its Taylor polynomial of degree 13 (truncation below
/// 4e-18 relatively, each step a fused multiply-add), then `2^k` applied as two exact powers of
/// two so that subnormal results come out right. Below -746 the result is 0, above
/// `ln(f64::MAX)` it is infinite, NaN stays NaN. Measured against the C library's `exp` (itself
/// within 0.51 ulp of `e^x`): at most 1 ulp apart on normal results (test
/// `fast_exp_is_within_one_ulp_of_libm`).
#[inline(always)]
pub fn exp(x: f64) -> f64 {
    const X_MAX: f64 = 709.782_712_893_384;
    // Comparisons written so that NaN passes through unchanged.
    let xc = if x < -746.0 { -746.0 } else { x };
    let xc = if xc > 710.0 { 710.0 } else { xc };
    let y = exp_clamped(xc);
    if x > X_MAX {
        f64::INFINITY
    } else {
        y
    }
}

/// [`exp`] of a non-positive argument (or NaN), the same bits without the test for overflow and
/// with `2^k` in fewer steps ([`exp_nonpositive_each`]): the pair terms' Gaussians and one-`exp`
/// `tanh` take `exp(-u)`, `u >= 0`. A positive argument is outside its domain: what it gives for
/// one is not `e^x`.
#[inline(always)]
pub fn exp_nonpositive(x: f64) -> f64 {
    exp_nonpositive_each([x])[0]
}

/// `e^x` for `x` in [-746, 710]: the steps of [`exp`] after its clamps.
#[inline(always)]
fn exp_clamped(xc: f64) -> f64 {
    exp_clamped_each([xc])[0]
}

/// [`exp_nonpositive`] of several arguments, each step taken for all of them before the next:
/// the same operations on each, so the same bits. A pair's three exponentials go through it
/// together, and the compiler then broadcasts most of the constants once for the three (in the
/// agent's decision loop 45 broadcasts instead of 57; docs/engine.md, "A pair's three
/// exponentials step by step").
///
/// For an argument in [-746, 0], `k` is in [-1077, 0], so `2^(k + 64)` is a normal number and
/// `(1 + q) 2^(k + 64)` in one fused operation is the rounded `1 + q` times `2^(k + 64)`
/// exactly; times `2^-64` it is then rounded once more only where the result is subnormal: the
/// same value as [`exp`]'s two powers of two (the rounded `1 + q` times `2^k`, rounded once),
/// in fewer steps, as one power of two comes from `k` and the other is a constant.
#[inline(always)]
pub fn exp_nonpositive_each<const M: usize>(x: [f64; M]) -> [f64; M] {
    let (k, q) = reduced_each(x.map(|x| if x < -746.0 { -746.0 } else { x }));
    each(|i| {
        let s = f64::from_bits(k[i].wrapping_add(1023 + 64) << 52);
        fma(q[i], s, s) * f64::from_bits((1023 - 64) << 52)
    })
}

/// [`exp_clamped`] of several arguments, step by step.
#[inline(always)]
fn exp_clamped_each<const M: usize>(xc: [f64; M]) -> [f64; M] {
    let (k, q) = reduced_each(xc);
    // k + 2048 as an unsigned integer (k is in [-1077, 1025]); 2^k = 2^k1 2^k2, k1 = floor(k/2).
    // (1 + q) 2^k1 in one fused operation is the rounded 1 + q times 2^k1 exactly (scaling by a
    // power of two commutes with rounding while the result is normal, and here it always is);
    // then 2^k2, which rounds once more only where the result is subnormal.
    each(|i| {
        let kb = k[i].wrapping_add(2048);
        let h = kb >> 1;
        let s1 = f64::from_bits((h - 1) << 52);
        let s2 = f64::from_bits((kb - h - 1) << 52);
        fma(q[i], s1, s1) * s2
    })
}

/// The steps of [`exp_clamped_each`] and [`exp_nonpositive_each`] before their powers of two:
/// `k = round(x / ln 2)` as a 64-bit two's complement integer, and `q = e^r - 1`.
#[inline(always)]
fn reduced_each<const M: usize>(xc: [f64; M]) -> ([u64; M], [f64; M]) {
    const LOG2E: f64 = std::f64::consts::LOG2_E;
    // fdlibm's split of ln 2: the high part has 32 significant bits.
    const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
    const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
    // 1.5 * 2^52: adding it rounds to an integer, which then sits in the low mantissa bits.
    const SHIFT: f64 = 6_755_399_441_055_744.0;
    const C: [f64; 14] = [
        1.0,
        1.0,
        1.0 / 2.0,
        1.0 / 6.0,
        1.0 / 24.0,
        1.0 / 120.0,
        1.0 / 720.0,
        1.0 / 5040.0,
        1.0 / 40320.0,
        1.0 / 362_880.0,
        1.0 / 3_628_800.0,
        1.0 / 39_916_800.0,
        1.0 / 479_001_600.0,
        1.0 / 6_227_020_800.0,
    ];
    // k = round(x / ln 2), ties to even. `t` holds it in its low mantissa bits (for 2^k below);
    // the chain to r takes it rounded directly, the same value as `t - SHIFT` (|y| < 2^51) and
    // one addition's latency shorter.
    let y = xc.map(|x| x * LOG2E);
    let t = y.map(|y| y + SHIFT);
    let kf = y.map(f64::round_ties_even);
    let r: [f64; M] = each(|i| fma(-kf[i], LN2_LO, fma(-kf[i], LN2_HI, xc[i])));
    // e^r = 1 + (r + r^2 h(r)), h of degree 11 by Estrin's scheme: a short dependency chain, and
    // the rounding of the two last, largest additions kept as in Horner's.
    let r2 = r.map(|r| r * r);
    let r4 = r2.map(|r2| r2 * r2);
    let a = |hi: usize, lo: usize| r.map(|r| fma(C[hi], r, C[lo]));
    let (a0, a1, a2, a3, a4, a5) = (a(3, 2), a(5, 4), a(7, 6), a(9, 8), a(11, 10), a(13, 12));
    let b0: [f64; M] = each(|i| fma(a1[i], r2[i], a0[i]));
    let b1: [f64; M] = each(|i| fma(a3[i], r2[i], a2[i]));
    let b2: [f64; M] = each(|i| fma(a5[i], r2[i], a4[i]));
    let h: [f64; M] = each(|i| fma(fma(b2[i], r4[i], b1[i]), r4[i], b0[i]));
    // k from t's low mantissa bits (t is in [2^52, 2^53), so its bits are SHIFT's plus k), and
    // e^r - 1.
    (
        t.map(|t| t.to_bits().wrapping_sub(SHIFT.to_bits())),
        each(|i| fma(r2[i], h[i], r[i])),
    )
}

/// `[f(0), ..., f(M - 1)]`: one step of [`exp_clamped_each`] for each argument.
#[inline(always)]
fn each<const M: usize>(f: impl Fn(usize) -> f64) -> [f64; M] {
    std::array::from_fn(f)
}

/// [`exp`] of one argument, outside the lane loops (the one-exp `tanh`, the arena's walls, the
/// intruder's terms): compiled with FMA and run where the CPU has it, else the baseline copy.
/// Both give the same bits (every `fma` is one rounding in each). The FMA copy is cheaper than the
/// `libm` crate's `exp`, which divides once: with that one, paper-sim ran 5 % slower
/// (docs/engine.md, "The rest of the step"). The baseline copy calls the C library's `fma` for
/// each fused operation, a price paid only on x86-64 CPUs without FMA (made before 2013).
#[inline]
pub fn exp1(x: f64) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("fma") {
            // SAFETY: the CPU has FMA, checked just above.
            return unsafe { exp_fma(x) };
        }
    }
    exp(x)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "fma")]
unsafe fn exp_fma(x: f64) -> f64 {
    exp(x)
}

/// `a b + c` rounded once. The lane loops (and [`exp1`]) are compiled with FMA where the CPU has it; elsewhere
/// this is the library's `fma`, also correctly rounded, so every CPU gives the same bits.
#[inline(always)]
pub(crate) fn fma(a: f64, b: f64, c: f64) -> f64 {
    a.mul_add(b, c)
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    fn ulps(a: f64, b: f64) -> u64 {
        (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs()
    }

    #[test]
    fn fast_exp_is_within_one_ulp_of_libm() {
        let mut worst = 0;
        let mut x = -745.0;
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        while x < 709.7 {
            // A dense sweep plus a pseudo-random offset in each step.
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            let jitter = (state >> 11) as f64 / (1u64 << 53) as f64 * 1e-3;
            let v = x + jitter;
            let (a, b) = (exp(v), v.exp());
            if b >= f64::MIN_POSITIVE {
                worst = worst.max(ulps(a, b));
            } else {
                assert!(
                    (a - b).abs() <= 2.0 * f64::from_bits(1),
                    "{v}: {a:e} vs {b:e}"
                );
            }
            x += 1e-3;
        }
        for v in [
            -1e-300, 0.0, -0.0, 1e-300, -1e-17, 1e-17, -0.5, 0.3465, -0.3466,
        ] {
            worst = worst.max(ulps(exp(v), v.exp()));
        }
        assert!(worst <= 1, "worst {worst} ulp");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-746.5), 0.0);
        assert_eq!(exp(f64::NEG_INFINITY), 0.0);
        assert_eq!(exp(-1e300), 0.0);
        assert_eq!(exp(709.8), f64::INFINITY);
        assert_eq!(exp(f64::INFINITY), f64::INFINITY);
        assert!(exp(f64::NAN).is_nan());
    }

    /// NaN, -inf, both zeros, a tiny and the most negative argument: the special values that
    /// the tests of `exp_nonpositive` and `exp_nonpositive_each` take beside their own.
    const NONPOSITIVE_SPECIALS: [f64; 6] =
        [f64::NAN, f64::NEG_INFINITY, -0.0, 0.0, -1e-300, -f64::MAX];

    #[test]
    fn nonpositive_arguments_give_exps_bits() {
        let mut x = -760.0;
        while x <= 0.0 {
            assert_eq!(exp_nonpositive(x).to_bits(), exp(x).to_bits(), "{x}");
            x += 0.011_3;
        }
        // Densely where the results are subnormal or the smallest normal ones: each is rounded
        // on the subnormal grid once, by either way of applying 2^k.
        let mut x = -746.0;
        while x < -700.0 {
            assert_eq!(exp_nonpositive(x).to_bits(), exp(x).to_bits(), "{x}");
            x += 3.7e-4;
        }
        // The special values, where the results turn subnormal, the smallest ones, and halfway
        // cases of k.
        for v in NONPOSITIVE_SPECIALS.into_iter().chain([
            -0.5 * std::f64::consts::LN_2,
            -1075.5 * std::f64::consts::LN_2,
            -1021.5 * std::f64::consts::LN_2,
            -708.396_418_532_264_1,
            -708.396_418_532_264,
            -745.133_219_101_941_1,
            -744.44,
            -746.0,
        ]) {
            assert_eq!(exp_nonpositive(v).to_bits(), exp(v).to_bits(), "{v}");
        }
    }

    #[test]
    fn arguments_taken_together_each_give_their_own_bits() {
        let specials: Vec<f64> = NONPOSITIVE_SPECIALS.into_iter().chain([-745.9]).collect();
        // The bits, but any NaN for a NaN: IEEE 754 leaves a NaN's sign to the operations.
        let bits = |v: f64| {
            if v.is_nan() {
                f64::NAN.to_bits()
            } else {
                v.to_bits()
            }
        };
        let mut x: f64 = -760.0;
        let mut n = 0;
        while x <= 0.0 {
            // Three unlike arguments at once, a special value in turn in each place.
            let mut args = [x, 0.37 * x * x.abs().sqrt() - 1.1, (x * 0.013).sin() - 0.5];
            args[n % 3] = if n % 5 == 0 {
                specials[n % specials.len()]
            } else {
                args[n % 3]
            };
            let together = exp_nonpositive_each(args);
            for (a, e) in args.iter().zip(together) {
                assert_eq!(bits(e), bits(exp(*a)), "{a} among {args:?}");
            }
            let [a, b] = exp_nonpositive_each([args[0], args[1]]);
            assert_eq!((bits(a), bits(b)), (bits(together[0]), bits(together[1])));
            x += 0.017_1;
            n += 1;
        }
    }

    /// The steps as first written: `k` as `t - SHIFT`, then `1 + q`, then the two powers of
    /// two as multiplications. The exponential takes `k` rounded directly and `(1 + q) 2^k1` in
    /// one fused operation, which must give the same bits (a NaN for a NaN).
    fn exp_as_first_written(x: f64) -> f64 {
        const SHIFT: f64 = 6_755_399_441_055_744.0;
        const LN2_HI: f64 = f64::from_bits(0x3fe6_2e42_fee0_0000);
        const LN2_LO: f64 = f64::from_bits(0x3dea_39ef_3579_3c76);
        let xc = if x < -746.0 { -746.0 } else { x };
        let xc = if xc > 710.0 { 710.0 } else { xc };
        let t = xc * std::f64::consts::LOG2_E + SHIFT;
        let kf = t - SHIFT;
        let r = fma(-kf, LN2_LO, fma(-kf, LN2_HI, xc));
        let c = |n: u32| 1.0 / (1..=n).map(f64::from).product::<f64>();
        let (r2, a) = (r * r, |hi: u32, lo: u32| fma(c(hi), r, c(lo)));
        let (b0, b1, b2) = (
            fma(a(5, 4), r2, a(3, 2)),
            fma(a(9, 8), r2, a(7, 6)),
            fma(a(13, 12), r2, a(11, 10)),
        );
        let r4 = r2 * r2;
        let p = 1.0 + fma(r2, fma(fma(b2, r4, b1), r4, b0), r);
        let kb = t.to_bits().wrapping_sub(SHIFT.to_bits()).wrapping_add(2048);
        let h = kb >> 1;
        let y = p * f64::from_bits((h - 1) << 52) * f64::from_bits((kb - h - 1) << 52);
        if x > 709.782_712_893_384 {
            f64::INFINITY
        } else {
            y
        }
    }

    #[test]
    fn the_shorter_chain_gives_the_first_steps_bits() {
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut x = -760.0;
        while x < 712.0 {
            state = state
                .wrapping_mul(6_364_136_223_846_793_005)
                .wrapping_add(1);
            let v = x + (state >> 11) as f64 / (1u64 << 53) as f64 * 1e-3;
            assert_eq!(exp(v).to_bits(), exp_as_first_written(v).to_bits(), "{v}");
            x += 7.3e-4;
        }
        // Halfway cases of k, both ends, and what the clamps do.
        for v in [
            0.5 * std::f64::consts::LN_2,
            -0.5 * std::f64::consts::LN_2,
            1.5 * std::f64::consts::LN_2,
            -1075.5 * std::f64::consts::LN_2,
            -745.133_219_101_941_1,
            -744.44,
            -708.396_418_532_264_1,
            709.782_712_893_384,
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            -1e-300,
            f64::NEG_INFINITY,
            f64::INFINITY,
        ] {
            assert_eq!(exp(v).to_bits(), exp_as_first_written(v).to_bits(), "{v}");
        }
        assert!(exp(f64::NAN).is_nan() && exp_as_first_written(f64::NAN).is_nan());
    }

    #[test]
    fn one_argument_gives_the_lane_loops_bits() {
        let mut x = -750.0;
        while x < 712.0 {
            assert_eq!(exp1(x).to_bits(), exp(x).to_bits(), "{x}");
            x += 0.013_7;
        }
        for v in [
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
            0.0,
            -0.0,
            1e-300,
        ] {
            assert_eq!(exp1(v).to_bits(), exp(v).to_bits(), "{v}");
        }
    }
}
