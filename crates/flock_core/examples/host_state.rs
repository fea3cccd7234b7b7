//! What the calling thread's core gives at the moment, beside an agent's decision at N = 10
//! (`flockz bench`'s pair interaction), round after round: `host_state [ROUNDS]` (default 10)
//! prints one line a round. Each reading is the best of three short loops whose instructions
//! are fixed (intrinsics in functions of their own, or assembly where the compiler would fold
//! the loop): the nanoseconds of one fused multiply-add that waits for the one before (the
//! clock), of an independent one on 256-bit and on 512-bit registers (the multiply pipes'
//! rate, and whether 512 bits take them once or twice), of an independent division and square
//! root (the divider), and the integer additions of ten independent chains a nanosecond (what
//! the core issues to this thread). A shared host's states show in which of these move with the
//! decision (docs/engine.md, "The host's states"). x86-64 with AVX-512 F only.

use flock_core::bench::pair_interaction_ns;

fn main() {
    let rounds: usize = std::env::args()
        .nth(1)
        .map_or(10, |r| r.parse().expect("rounds"));
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::is_x86_feature_detected as has;
        if !(has!("avx512f") && has!("fma")) {
            eprintln!("host_state reads x86-64 cores with AVX-512 F and FMA only");
            std::process::exit(2);
        }
        println!(
            "ns each: dependent fma | independent fma ymm, zmm | div ymm, zmm | sqrt ymm, zmm \
             | integer adds a ns | a pair at N = 10 (ns)"
        );
        for _ in 0..rounds {
            // SAFETY: the CPU has AVX-512 F and FMA (checked above).
            let r = unsafe { x86::reading() };
            let pair = x86::best(|| pair_interaction_ns(10, 20_000, 1));
            println!(
                "{:.3} | {:.3} {:.3} | {:.3} {:.3} | {:.3} {:.3} | {:.2} | {:.2}",
                r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], pair
            );
        }
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = rounds;
        eprintln!("host_state reads x86-64 cores only");
        std::process::exit(2);
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::asm;
    use std::arch::x86_64::*;
    use std::hint::black_box;
    use std::time::Instant;

    const ITERATIONS: usize = 400_000;

    /// The best (least) of three timings of `f`, which returns the nanoseconds of one operation.
    pub(super) fn best(f: impl Fn() -> f64) -> f64 {
        (0..3).map(|_| f()).fold(f64::INFINITY, f64::min)
    }

    /// Nanoseconds since `start`, per operation of `ops`.
    fn per_op(start: Instant, ops: usize) -> f64 {
        start.elapsed().as_secs_f64() * 1e9 / ops as f64
    }

    /// `[dependent fma, fma ymm, fma zmm, div ymm, div zmm, sqrt ymm, sqrt zmm]` in ns each, then
    /// integer additions a ns.
    #[target_feature(enable = "avx512f,avx2,fma")]
    pub(super) unsafe fn reading() -> [f64; 8] {
        [
            best(|| unsafe { dependent_fma() }),
            best(|| unsafe { fma_ymm() }),
            best(|| unsafe { fma_zmm() }),
            best(|| unsafe { div_ymm() }),
            best(|| unsafe { div_zmm() }),
            best(|| unsafe { sqrt_ymm() }),
            best(|| unsafe { sqrt_zmm() }),
            1.0 / best(integer_add),
        ]
    }

    #[target_feature(enable = "fma")]
    unsafe fn dependent_fma() -> f64 {
        let (m, c) = (_mm_set_sd(0.999_999_9), _mm_set_sd(1e-9));
        let mut x = _mm_set_sd(1.0);
        let start = Instant::now();
        for _ in 0..ITERATIONS {
            x = _mm_fmadd_sd(x, m, c);
            x = _mm_fmadd_sd(x, m, c);
            x = _mm_fmadd_sd(x, m, c);
            x = _mm_fmadd_sd(x, m, c);
        }
        black_box(x);
        per_op(start, 4 * ITERATIONS)
    }

    /// A function timing twelve independent chains of one operation `op` on the registers
    /// `$set` fills, `ITERATIONS / 4` operations each; it returns nanoseconds per operation.
    macro_rules! independent {
        ($name:ident, $feature:literal, $set:ident, $op:expr) => {
            #[target_feature(enable = $feature)]
            unsafe fn $name() -> f64 {
                let b = $set(1.000_000_1);
                let c = $set(1e-9);
                let mut a = [$set(1.5); 12];
                for (k, v) in a.iter_mut().enumerate() {
                    *v = $set(1.5 + k as f64);
                }
                let op = $op;
                let start = Instant::now();
                for _ in 0..ITERATIONS / 4 {
                    for v in a.iter_mut() {
                        *v = op(*v, b, c);
                    }
                }
                black_box(a);
                per_op(start, 12 * (ITERATIONS / 4))
            }
        };
    }

    independent!(fma_ymm, "avx2,fma", _mm256_set1_pd, |a, b, c| {
        _mm256_fmadd_pd(a, b, c)
    });
    independent!(fma_zmm, "avx512f,fma", _mm512_set1_pd, |a, b, c| {
        _mm512_fmadd_pd(a, b, c)
    });
    independent!(div_ymm, "avx2", _mm256_set1_pd, |a, b, _| _mm256_div_pd(
        a, b
    ));
    independent!(div_zmm, "avx512f", _mm512_set1_pd, |a, b, _| _mm512_div_pd(
        a, b
    ));
    independent!(sqrt_ymm, "avx2", _mm256_set1_pd, |a, _, _| _mm256_sqrt_pd(
        a
    ));
    independent!(sqrt_zmm, "avx512f", _mm512_set1_pd, |a, _, _| {
        _mm512_sqrt_pd(a)
    });

    /// Nanoseconds per integer addition of ten independent chains (in assembly: the compiler
    /// would fold a loop of additions of one).
    fn integer_add() -> f64 {
        let mut a = [0u64; 10];
        let start = Instant::now();
        // SAFETY: additions on registers only.
        unsafe {
            asm!(
                "2:",
                "add {a0}, {one}",
                "add {a1}, {one}",
                "add {a2}, {one}",
                "add {a3}, {one}",
                "add {a4}, {one}",
                "add {a5}, {one}",
                "add {a6}, {one}",
                "add {a7}, {one}",
                "add {a8}, {one}",
                "add {a9}, {one}",
                "dec {n}",
                "jnz 2b",
                a0 = inout(reg) a[0],
                a1 = inout(reg) a[1],
                a2 = inout(reg) a[2],
                a3 = inout(reg) a[3],
                a4 = inout(reg) a[4],
                a5 = inout(reg) a[5],
                a6 = inout(reg) a[6],
                a7 = inout(reg) a[7],
                a8 = inout(reg) a[8],
                a9 = inout(reg) a[9],
                one = in(reg) 1u64,
                n = inout(reg) 4 * ITERATIONS => _,
                options(nomem, nostack),
            );
        }
        black_box(a);
        per_op(start, 40 * ITERATIONS)
    }
}
