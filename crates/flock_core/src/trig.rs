//! The `libm` crate's `sin` and `sincos` of several arguments at once, one to a lane, with the
//! bits `libm` gives each: runs side by side (`run_lanes.rs`) take a sine in the vertical
//! smoothing of every decision and a sine and a cosine of every vehicle's turn per physics step.
//!
//! Where `|x|` is below about pi/4 (the high word of `|x|` at most `0x3fe921fb`), `libm` takes no
//! argument reduction and evaluates its kernel polynomials `k_sin` and `k_cos` (fdlibm's)
//! directly; below 2^-26 (`sin`) or 2^-27 sqrt(2) (`sincos`) it returns `x` (and 1). Here the
//! kernels are computed in every lane, in the same operations in the same order (no fused
//! operation, as in `libm`), so that the compiler vectorises them, and the answer of each lane
//! is the kernel's, `x`'s, or, for a lane beyond pi/4 (or infinite, or NaN), `libm`'s own call.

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

/// `k_cos(x, 0)`.
#[inline(always)]
fn kernel_cos(x: f64) -> f64 {
    let y = 0.0;
    let z = x * x;
    let w = z * z;
    let r = z * (C[0] + z * (C[1] + z * C[2])) + w * w * (C[3] + z * (C[4] + z * C[5]));
    let hz = 0.5 * z;
    let w = 1.0 - hz;
    w + (((1.0 - w) - hz) + (z * r - x * y))
}

/// `libm::sin` of every lane, bit for bit.
#[inline]
pub fn sin_lanes<const L: usize>(x: [f64; L]) -> [f64; L] {
    let mut out = x.map(kernel_sin);
    for (o, &x) in out.iter_mut().zip(&x) {
        let ix = high(x);
        if ix < 0x3e50_0000 {
            *o = x;
        } else if ix > KERNEL_MAX {
            *o = libm::sin(x);
        }
    }
    out
}

/// `libm::sincos` of every lane, bit for bit: the sines and the cosines.
#[inline]
pub fn sincos_lanes<const L: usize>(x: [f64; L]) -> ([f64; L], [f64; L]) {
    let (mut sin, mut cos) = (x.map(kernel_sin), x.map(kernel_cos));
    for ((s, c), &x) in sin.iter_mut().zip(cos.iter_mut()).zip(&x) {
        let ix = high(x);
        if ix < 0x3e46_a09e {
            (*s, *c) = (x, 1.0);
        } else if ix > KERNEL_MAX {
            (*s, *c) = libm::sincos(x);
        }
    }
    (sin, cos)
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
        for hi in [0x3e50_0000u64, 0x3e46_a09e, 0x3fe9_21fb, 0x3fe9_21fc] {
            for lo in [0u64, 1, 0xffff_ffff] {
                for d in [-1i64, 0, 1] {
                    let bits = ((hi << 32) | lo).wrapping_add_signed(d);
                    xs.push(f64::from_bits(bits));
                }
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
        let s = sin_lanes(xs);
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
        // The vertical smoothing's arguments lie in [-1, 1], the turns per step near 0.
        let m = 400_000;
        for i in 0..m / 4 {
            let x = std::array::from_fn(|r| -1.2 + 2.4 * (4 * i + r) as f64 / m as f64);
            check(x);
            check(x.map(|x| x * 1e-3));
        }
    }

    proptest! {
        #[test]
        fn lanes_give_libms_bits_on_random_arguments(
            x in prop::array::uniform4(prop_oneof![
                -1.0f64..1.0,
                -1e-6f64..1e-6,
                any::<f64>(),
            ])
        ) {
            check(x);
        }
    }
}
