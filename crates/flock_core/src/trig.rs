//! The `libm` crate's `sin` and `sincos` of several arguments at once, one to a lane, with the
//! bits `libm` gives each: runs side by side (`run_lanes.rs`) take a sine in the vertical
//! smoothing of every decision, and a sine and a cosine of every vehicle's mid-step course and
//! of its turn per physics step.
//!
//! `libm` (fdlibm's algorithms) evaluates two kernel polynomials, `k_sin` and `k_cos`, of the
//! argument itself where `|x|` is below about pi/4 (the high word of `|x|` at most
//! `0x3fe921fb`), and of the argument less one to four quarter turns up to about 9 pi / 4; below
//! 2^-26 (`sin`) or 2^-27 sqrt(2) (`sincos`) it returns `x` (and 1). Here the kernels (and, for
//! `sincos`, that reduction) are computed in every lane, in the same operations in the same
//! order (no fused operation, as in `libm`): the sine in portable code, inlined into the AVX2
//! loop of the own terms of runs side by side, which the compiler vectorises; `sincos` in AVX2
//! instructions where the CPU has them, called from the AVX2 code of the physics so that its
//! lanes stay in registers. Each lane then takes the kernels', `x`'s, or, for an argument beyond
//! them (or at one of the few points where `libm` reduces more finely, or infinite, or NaN),
//! `libm`'s own call.

/// `k_sin`'s coefficients (fdlibm's `S1` to `S6`), by their bits.
const S: [f64; 6] = [
    f64::from_bits(0xbfc5_5555_5555_5549),
    f64::from_bits(0x3f81_1111_1110_f8a6),
    f64::from_bits(0xbf2a_01a0_19c1_61d5),
    f64::from_bits(0x3ec7_1de3_57b1_fe7d),
    f64::from_bits(0xbe5a_e5e6_8a2b_9ceb),
    f64::from_bits(0x3de5_d93a_5acf_d57c),
];

/// `k_cos`'s coefficients (fdlibm's `C1` to `C6`), by their bits.
const C: [f64; 6] = [
    f64::from_bits(0x3fa5_5555_5555_554c),
    f64::from_bits(0xbf56_c16c_16c1_5177),
    f64::from_bits(0x3efa_01a0_19cb_1590),
    f64::from_bits(0xbe92_7e4f_809c_52ad),
    f64::from_bits(0x3e21_ee9e_bdb4_b1c4),
    f64::from_bits(0xbda8_fae9_be88_38d4),
];

/// The high word of `|x|`, which `libm` compares with its thresholds.
#[inline(always)]
fn high(x: f64) -> u32 {
    (x.to_bits() >> 32) as u32 & 0x7fff_ffff
}

/// Whether `libm` evaluates the kernels without reducing `x`: `|x|` about pi/4 or less.
const KERNEL_MAX: u32 = 0x3fe9_21fb;

/// `k_sin(x, 0, 0)`.
#[inline(always)]
fn kernel_sin(x: f64) -> f64 {
    let z = x * x;
    let w = z * z;
    let r = S[1] + z * (S[2] + z * S[3]) + z * w * (S[4] + z * S[5]);
    let v = z * x;
    x + v * (S[0] + z * r)
}

/// `libm::sin` of each of `x` into `out`, bit for bit: the kernel (or `x` itself, below 2^-26)
/// in a loop the compiler vectorises, then `libm`'s own call for the few beyond about pi/4.
#[inline(always)]
pub(crate) fn sin_each(x: &[f64], out: &mut [f64]) {
    for (o, &x) in out.iter_mut().zip(x) {
        *o = if high(x) < 0x3e50_0000 {
            x
        } else {
            kernel_sin(x)
        };
    }
    for (o, &x) in out.iter_mut().zip(x) {
        if high(x) > KERNEL_MAX {
            *o = libm::sin(x);
        }
    }
}

/// Below this `|x|` (high word `0x3e46a09e`, about 2^-27 sqrt(2)) `libm::sincos` returns `x` and 1.
const SINCOS_TINY: f64 = f64::from_bits(0x3e46_a09e << 32);

/// The least double above every double whose high word is `w`: for `|x|` not NaN, the high word
/// of `|x|` is at most `w` exactly where `|x| < above(w)`. The thresholds of `libm` on the high
/// word are taken as comparisons of doubles, which vectorise.
const fn above(w: u64) -> f64 {
    f64::from_bits((w + 1) << 32)
}

/// `libm::sincos` of each of four lanes, bit for bit: the sines and the cosines. Where the CPU
/// has AVX2, up to about 9 pi / 4 in AVX2 instructions (`sincos_avx2`); `libm`'s own call
/// otherwise, and for the lanes beyond.
#[inline]
pub fn sincos_lanes(x: [f64; 4]) -> ([f64; 4], [f64; 4]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            use std::arch::x86_64::*;
            let (mut sin, mut cos) = ([0.0; 4], [0.0; 4]);
            // SAFETY: the CPU has AVX2, checked just above; the arrays hold four lanes each.
            unsafe {
                let (s, c) = sincos_avx2(_mm256_loadu_pd(x.as_ptr()));
                _mm256_storeu_pd(sin.as_mut_ptr(), s);
                _mm256_storeu_pd(cos.as_mut_ptr(), c);
            }
            return (sin, cos);
        }
    }
    let both = x.map(libm::sincos);
    (both.map(|b| b.0), both.map(|b| b.1))
}

/// [`sincos_lanes`] in AVX2 instructions, branch-free: `libm`'s reduction by one to four quarter
/// turns (the first cases of its `rem_pio2`: pi/2 in two parts, `PIO2_1` and `PIO2_1T`, times
/// `n` chosen by the high word), the kernels `k_sin` and `k_cos` of the reduced argument
/// `y0 + y1` (of `x` itself where `|x|` is below about pi/4), and the quadrant. Each `_mm256`
/// operation is the scalar code's IEEE operation in every lane (no fused one), so the bits are
/// `libm`'s. `libm`'s own call for a lane beyond 9 pi / 4, at the few points where it reduces
/// more finely (the high words of pi/2, pi, 3 pi / 2 and 2 pi), infinite or NaN; `x` and 1
/// below 2^-27 sqrt(2), as `libm` returns.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
#[inline]
pub(crate) unsafe fn sincos_avx2(
    xv: std::arch::x86_64::__m256d,
) -> (std::arch::x86_64::__m256d, std::arch::x86_64::__m256d) {
    use std::arch::x86_64::*;
    const PIO2_1: f64 = f64::from_bits(0x3ff9_21fb_5440_0000);
    const PIO2_1T: f64 = f64::from_bits(0x3dd0_b461_1a62_6331);
    let k = |c: f64| _mm256_set1_pd(c);
    let (add, sub, mul) = (
        |a, b| _mm256_add_pd(a, b),
        |a, b| _mm256_sub_pd(a, b),
        |a, b| _mm256_mul_pd(a, b),
    );
    // `pick(a, b, m)`: b where the mask m is set, a elsewhere.
    let pick = |a, b, m| _mm256_blendv_pd(a, b, m);
    let (zero, one, sign) = (k(0.0), k(1.0), k(-0.0));
    let a = _mm256_andnot_pd(sign, xv);
    let small = _mm256_cmp_pd::<_CMP_LT_OQ>(a, k(above(KERNEL_MAX as u64)));
    let step = |w: u64| _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(a, k(above(w))), one);
    let n = add(
        add(add(one, step(0x4002_d97c)), step(0x400f_6a7a)),
        step(0x4015_fdbc),
    );
    let negative = _mm256_cmp_pd::<_CMP_LT_OQ>(xv, zero);
    // `x + c` is `x - (-c)` bit for bit: the negative side subtracts the negated parts.
    let flip = _mm256_and_pd(negative, sign);
    let hi = _mm256_xor_pd(mul(n, k(PIO2_1)), flip);
    let lo = _mm256_xor_pd(mul(n, k(PIO2_1T)), flip);
    let z = sub(xv, hi);
    let y0 = sub(z, lo);
    let y1 = sub(sub(z, y0), lo);
    let y0 = pick(y0, xv, small);
    let y1 = pick(y1, zero, small);
    let zz = mul(y0, y0);
    let w = mul(zz, zz);
    let s = S.map(k);
    let rs = add(
        add(s[1], mul(zz, add(s[2], mul(zz, s[3])))),
        mul(mul(zz, w), add(s[4], mul(zz, s[5]))),
    );
    let v = mul(zz, y0);
    let s_small = add(y0, mul(v, add(s[0], mul(zz, rs))));
    let s_tail = sub(
        y0,
        sub(
            sub(mul(zz, sub(mul(k(0.5), y1), mul(v, rs))), y1),
            mul(v, s[0]),
        ),
    );
    let sv = pick(s_tail, s_small, small);
    let c = C.map(k);
    let rc = add(
        mul(zz, add(c[0], mul(zz, add(c[1], mul(zz, c[2]))))),
        mul(mul(w, w), add(c[3], mul(zz, add(c[4], mul(zz, c[5]))))),
    );
    let hz = mul(k(0.5), zz);
    let wc = sub(one, hz);
    let cv = add(
        wc,
        add(sub(sub(one, wc), hz), sub(mul(zz, rc), mul(y0, y1))),
    );
    // The quadrant, `n & 3` with n negative on the negative side.
    let q = pick(n, sub(k(4.0), n), negative);
    let q = pick(q, zero, _mm256_cmp_pd::<_CMP_EQ_OQ>(q, k(4.0)));
    let q = pick(q, zero, small);
    let is = |v: f64| _mm256_cmp_pd::<_CMP_EQ_OQ>(q, k(v));
    let swap = _mm256_or_pd(is(1.0), is(3.0));
    let (so, co) = (pick(sv, cv, swap), pick(cv, sv, swap));
    let sin_flip = _mm256_and_pd(_mm256_cmp_pd::<_CMP_GE_OQ>(q, k(2.0)), sign);
    let cos_flip = _mm256_and_pd(_mm256_or_pd(is(1.0), is(2.0)), sign);
    let (sin, cos) = (_mm256_xor_pd(so, sin_flip), _mm256_xor_pd(co, cos_flip));
    // The lanes `libm` answers otherwise: below 2^-27 sqrt(2), beyond 9 pi / 4 (or NaN), and at
    // the high words where it reduces more finely.
    let word_is = |w: u64| {
        _mm256_and_pd(
            _mm256_cmp_pd::<_CMP_GE_OQ>(a, k(f64::from_bits(w << 32))),
            _mm256_cmp_pd::<_CMP_LT_OQ>(a, k(above(w))),
        )
    };
    let apart = [
        _mm256_cmp_pd::<_CMP_LT_OQ>(a, k(SINCOS_TINY)),
        _mm256_cmp_pd::<_CMP_NLT_UQ>(a, k(above(0x401c_463b))),
        word_is(0x3ff9_21fb),
        word_is(0x4009_21fb),
        word_is(0x4012_d97c),
        word_is(0x4019_21fb),
    ];
    let rare = _mm256_movemask_pd(
        apart
            .into_iter()
            .reduce(|m, n| _mm256_or_pd(m, n))
            .unwrap_or(zero),
    );
    if rare == 0 {
        return (sin, cos);
    }
    let (mut xs, mut ss, mut cs) = ([0.0; 4], [0.0; 4], [0.0; 4]);
    _mm256_storeu_pd(xs.as_mut_ptr(), xv);
    _mm256_storeu_pd(ss.as_mut_ptr(), sin);
    _mm256_storeu_pd(cs.as_mut_ptr(), cos);
    for r in (0..4).filter(|&r| rare & (1 << r) != 0) {
        (ss[r], cs[r]) = if xs[r].abs() < SINCOS_TINY {
            (xs[r], 1.0)
        } else {
            libm::sincos(xs[r])
        };
    }
    (_mm256_loadu_pd(ss.as_ptr()), _mm256_loadu_pd(cs.as_ptr()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// Arguments around every threshold and special value, and across the kernels' range.
    fn awkward() -> Vec<f64> {
        let mut xs = vec![
            0.0,
            -0.0,
            f64::MIN_POSITIVE,
            f64::from_bits(1),
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            std::f64::consts::FRAC_PI_4,
            1.0,
            3.0,
            1e300,
        ];
        for hi in [
            0x3e50_0000u64,
            0x3e46_a09e,
            0x3fe9_21fb,
            0x3fe9_21fc,
            0x3ff9_21fb,
            0x4002_d97c,
            0x4009_21fb,
            0x400f_6a7a,
            0x4012_d97c,
            0x4015_fdbc,
            0x4019_21fb,
            0x401c_463b,
        ] {
            for lo in [0u64, 1, 0xffff_ffff] {
                for d in [-1i64, 0, 1] {
                    let bits = ((hi << 32) | lo).wrapping_add_signed(d);
                    xs.push(f64::from_bits(bits));
                }
            }
        }
        // The doubles nearest a multiple of pi/2, where the reduction cancels most.
        for k in 1..=5 {
            let near = k as f64 * std::f64::consts::FRAC_PI_2;
            for d in -3i64..=3 {
                xs.push(f64::from_bits(near.to_bits().wrapping_add_signed(d)));
            }
        }
        let negated: Vec<f64> = xs.iter().map(|x| -x).collect();
        xs.extend(negated);
        xs
    }

    fn same_bits(a: f64, b: f64) -> bool {
        a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())
    }

    fn check(xs: [f64; 4]) {
        let mut s = [0.0; 4];
        sin_each(&xs, &mut s);
        let (ss, cc) = sincos_lanes(xs);
        for (r, &x) in xs.iter().enumerate() {
            assert!(same_bits(s[r], libm::sin(x)), "sin({x:e})");
            let (ls, lc) = libm::sincos(x);
            assert!(
                same_bits(ss[r], ls) && same_bits(cc[r], lc),
                "sincos({x:e})"
            );
        }
    }

    #[test]
    fn lanes_give_libms_bits_at_the_thresholds_and_special_values() {
        let xs = awkward();
        for chunk in xs.chunks(4) {
            let mut four = [0.5; 4];
            four[..chunk.len()].copy_from_slice(chunk);
            check(four);
        }
    }

    #[test]
    fn lanes_give_libms_bits_on_a_dense_sweep() {
        // The vertical smoothing's arguments lie in [-1, 1], the turns per step near 0, the
        // mid-step courses in [0, 2 pi) give or take a turn per step.
        let m = 400_000;
        for i in 0..m / 4 {
            let x = std::array::from_fn(|r| -1.2 + 2.4 * (4 * i + r) as f64 / m as f64);
            check(x);
            check(x.map(|x| x * 1e-3));
            check(x.map(|x| x * 7.0));
        }
    }

    proptest! {
        #[test]
        fn lanes_give_libms_bits_on_random_arguments(
            x in prop::array::uniform4(prop_oneof![
                -1.0f64..1.0,
                -8.0f64..8.0,
                -1e-6f64..1e-6,
                any::<f64>(),
            ])
        ) {
            check(x);
        }
    }
}
