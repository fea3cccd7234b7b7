//! The fast pair path: a decision's candidates as structure-of-arrays lanes, the four pair terms
//! and the influence of every candidate computed branch-free over them (a loop the compiler
//! vectorises; on x86-64 an AVX2+FMA or AVX-512 copy of it is chosen at run time, [`Simd`]),
//! then the k most influential picked in one pass without sorting; for a whole swarm, blocks of
//! pairs with both directions computed at once. One scratch per thread, reused by every decision
//! and every run on that thread. It computes `decision::decide_reference`'s formulas in the same
//! order, with fused multiply-adds and its own `exp` (`exp.rs`); `docs/engine.md`, "The fast
//! pair path", gives the layout, the error bounds and the measurements.

use std::cell::RefCell;
use std::ops::Range;

use crate::exp::{exp_nonpositive_each, fma};
use crate::geometry::Kinematics;
use crate::interaction::PairTerms;
use crate::neighbors::{Chosen, TopK};
use crate::params::{Params, Scales};

/// Candidates per chunk of the lane loop; the candidate arrays are padded to a multiple of it.
pub const LANES: usize = 4;

/// `n` lanes rounded up to a multiple of [`LANES`]: the length of the loops over them.
#[inline(always)]
fn padded(n: usize) -> usize {
    n.div_ceil(LANES) * LANES
}

/// The shortest loop of one run's decisions that [`Simd::for_length`] runs in eight lanes: below
/// it, the eight-lane copy would run nothing but a four-lane step.
pub const AVX512_FROM: usize = 2 * LANES;

/// The lanes of a loop over `len` lanes that the eight-lane copy takes eight at a time (a
/// multiple of eight); the rest, four lanes or none (every loop's length is a multiple of
/// [`LANES`]), go in one four-lane step ([`eight_lane_steps`]), where the eight-lane loop would
/// run them one lane at a time. Every copy gives the same bits.
#[inline(always)]
pub(crate) fn in_eights(len: usize) -> usize {
    len - len % (2 * LANES)
}

/// The steps in which the eight-lane copy runs a loop over `len` lanes (a multiple of
/// [`LANES`]), each handed to `step` as a range of lanes: the eights before the last in a loop,
/// then the last eight and the four left over (if any) each as a range of constant length. The
/// compiler makes those two straight-line code in one function, an eight-lane and a four-lane
/// step whose chains the CPU overlaps, and takes the constants they need where they are used
/// instead of holding them for a loop; a decision among N = 10 (twelve lanes) is one of each
/// (docs/engine.md, "The last eight lanes and the four left over in one run of code").
#[inline(always)]
pub(crate) fn eight_lane_steps(len: usize, mut step: impl FnMut(Range<usize>)) {
    let wide = in_eights(len);
    if wide > 0 {
        let last = wide - 2 * LANES;
        step(0..last);
        step(last..last + 2 * LANES);
    }
    if wide < len {
        step(wide..wide + LANES);
    }
}

/// Which compiled copy of the lane loops runs. All give the same bits: the same IEEE operations
/// lane by lane, and every `fma` a single rounding in each (an instruction in the AVX copies,
/// the library's correctly rounded `fma` in the baseline one).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Simd {
    /// x86-64 with AVX-512 F, DQ and VL: eight f64 lanes.
    Avx512,
    /// x86-64 with AVX2 and FMA: four f64 lanes.
    Avx2,
    /// The target's baseline (SSE2 on x86-64: two f64 lanes, no FMA instruction).
    Baseline,
}

impl Simd {
    /// The widest copy this CPU runs (detected once; the result is cached by the standard
    /// library).
    pub fn detect() -> Simd {
        #[cfg(target_arch = "x86_64")]
        {
            use std::arch::is_x86_feature_detected as has;
            if has!("avx512f") && has!("avx512dq") && has!("avx512vl") && has!("fma") {
                return Simd::Avx512;
            }
            if has!("avx2") && has!("fma") {
                return Simd::Avx2;
            }
        }
        Simd::Baseline
    }

    /// The copy to run over a loop of `lanes` lanes: AVX-512 only from `from` lanes up
    /// ([`AVX512_FROM`] for one run's loops, [`crate::run_lanes::AVX512_FROM`] for runs side by
    /// side), AVX2 below.
    pub fn for_length(self, lanes: usize, from: usize) -> Simd {
        if self == Simd::Avx512 && lanes < from {
            Simd::Avx2
        } else {
            self
        }
    }

    /// Every copy this CPU can run, widest first (for the tests that compare them).
    pub fn available() -> Vec<Simd> {
        let all = [Simd::Avx512, Simd::Avx2, Simd::Baseline];
        let widest = all.iter().position(|&s| s == Simd::detect()).unwrap_or(2);
        all[widest..].to_vec()
    }
}

/// The constants of the pair terms, read once per decision.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Consts {
    pub(crate) s: Scales,
    pub(crate) d0_z: f64,
    pub(crate) g_ali: f64,
    pub(crate) a_ali: f64,
    pub(crate) g_att: f64,
    pub(crate) a_att: f64,
    pub(crate) g_acc: f64,
    pub(crate) g_z: f64,
}

impl Consts {
    pub(crate) fn of(p: &Params) -> Self {
        Consts {
            s: Scales::of(p),
            d0_z: p.d0_z,
            g_ali: p.g_ali,
            a_ali: p.a_ali,
            g_att: p.g_att,
            a_att: p.a_att,
            g_acc: p.g_acc,
            g_z: p.g_z,
        }
    }
}

/// The observer's part of every pair: position, course and horizontal speed.
#[derive(Clone, Copy, Debug)]
struct Own {
    x: f64,
    y: f64,
    z: f64,
    c: f64,
    s: f64,
    speed: f64,
}

/// What a pair shares whichever of the two looks, from `(dx, dy, dz)` = j - i: the unit bearing
/// `(bx, by)` ((1, 0) when horizontally coincident, `atan2(0, 0) = 0`), whether they are apart,
/// `d`, and the four distance profiles (the vertical one for i looking at j). All the square
/// roots, divisions and exponentials of a pair are here. Same operations, same order as
/// `Separation::between` and `Profiles::of`, with selections instead of branches and the three
/// exponentials taken together by [`exp_nonpositive_each`] for the C library's `exp`.
#[derive(Clone, Copy, Debug)]
struct Shared {
    bx: f64,
    by: f64,
    apart: bool,
    f_ali: f64,
    f_att: f64,
    f_v: f64,
    f_z: f64,
}

#[inline(always)]
fn shared(k: &Consts, dx: f64, dy: f64, dz: f64) -> Shared {
    let s = &k.s;
    let dzw = dz * s.inv_sigma_z;
    let rho2 = fma(dx, dx, dy * dy);
    let rho = rho2.sqrt();
    let inv = 1.0 / rho;
    let apart = rho > 0.0;
    let bx = if apart { dx * inv } else { 1.0 };
    let by = if apart { dy * inv } else { 0.0 };
    let d = fma(dzw, dzw, rho2).sqrt();
    let ra = d * s.inv_l_ali;
    let rt = d * s.inv_l_att;
    let f_att = fma(d, s.inv_d0_att, -1.0) / fma(rt, rt, 1.0);
    let f_v = fma(d, s.inv_d0_v, -1.0) / fma(d, s.inv_l_acc, 1.0);
    let sign = if dz >= 0.0 { 1.0 } else { -1.0 };
    let rz = d * s.inv_l_z;
    let tx = fma(-sign, k.d0_z, dz) * s.inv_a_z;
    let [g_ali, e, g_z] = exp_nonpositive_each([-ra * ra, -2.0 * tx.abs(), -rz * rz]);
    let f_ali = fma(d, s.inv_d0_ali, 1.0) * g_ali;
    let th = ((1.0 - e) / (1.0 + e)).copysign(tx);
    let f_z = th * g_z;
    Shared {
        bx,
        by,
        apart,
        f_ali,
        f_att,
        f_v,
        f_z,
    }
}

impl Shared {
    /// The same pair seen from j: what [`shared`] gives for `(-dx, -dy, -dz)`, bit for bit
    /// (negation is exact, squares and distances are unchanged, the vertical profile is odd in
    /// dz except that dz = 0 counts as above both ways).
    #[inline(always)]
    fn reversed(&self, dz: f64) -> Shared {
        Shared {
            bx: if self.apart { -self.bx } else { 1.0 },
            by: if self.apart { -self.by } else { 0.0 },
            f_z: if dz == 0.0 { self.f_z } else { -self.f_z },
            ..*self
        }
    }
}

/// The terms of one pair from its shared part and the two courses: `(dphi_ali, dphi_att, dv,
/// dvz, I^2)`, the same operations as `Separation::seen_by`, `terms_with` and
/// `influence_squared`. The gains `(g_ali, g_att)` come apart from `k`: runs side by side
/// (`run_lanes.rs`) each have their own.
#[inline(always)]
fn terms(
    o: &Own,
    k: &Consts,
    (g_ali, g_att): (f64, f64),
    h: &Shared,
    cj: f64,
    sj: f64,
) -> (f64, f64, f64, f64, f64) {
    let cos_psi = fma(h.bx, o.c, h.by * o.s);
    let sin_psi = fma(h.by, o.c, -(h.bx * o.s));
    let sin_dphi = fma(sj, o.c, -(cj * o.s));
    let ali = g_ali * h.f_ali * sin_dphi * fma(k.a_ali, cos_psi, 1.0);
    let att = g_att * h.f_att * sin_psi * fma(-k.a_att, cos_psi, 1.0);
    let dv = k.g_acc * cos_psi * h.f_v;
    let dvz = k.g_z * h.f_z;
    let turn = o.speed * (ali + att);
    (ali, att, dv, dvz, fma(turn, turn, fma(dvz, dvz, dv * dv)))
}

/// One pair, candidate j seen by `o`.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn pair(
    o: &Own,
    k: &Consts,
    xj: f64,
    yj: f64,
    zj: f64,
    cj: f64,
    sj: f64,
) -> (f64, f64, f64, f64, f64) {
    let h = shared(k, xj - o.x, yj - o.y, zj - o.z);
    terms(o, k, (k.g_ali, k.g_att), &h, cj, sj)
}

/// The terms of one decision's candidates (the outputs of its lane steps, which read the
/// candidates where the caller keeps them, `step_from`), one array per quantity, and the
/// whole-swarm pass's block of pairs.
#[derive(Clone, Debug, Default)]
pub struct Lanes {
    ali: Vec<f64>,
    att: Vec<f64>,
    dv: Vec<f64>,
    dvz: Vec<f64>,
    isq: Vec<f64>,
    picked: Vec<usize>,
    /// A block of the unordered pairs of a whole swarm, for [`Lanes::choose_each`].
    pairs: PairBlock,
    /// Each agent's current k-th influence and its id, while [`Lanes::choose_each`] runs.
    kth: Vec<(f64, u32)>,
    /// Where k is at most [`PLACES_MAX`], each agent's k places (most influential first) and how
    /// many of them are taken, while [`Lanes::choose_each`] runs.
    places: Vec<Chosen>,
    taken: Vec<u32>,
    /// The copy of the lane loops to run; `None`: by the CPU and the loop's length
    /// ([`Simd::detect`], [`Simd::for_length`]).
    simd: Option<Simd>,
}

/// Pairs per block of the whole-swarm pass: its arrays (about 50 KB) stay in the first-level
/// and second-level caches whatever the size of the swarm.
const PAIR_BLOCK: usize = 256;

/// One block of unordered pairs (a, b), a < b: their agents' indices; the separation `b - a` and
/// both agents' course and speed (inputs); the terms and influence of b seen by a (`ab`) and of
/// a seen by b (`ba`), each `[dphi_ali, dphi_att, dv, dvz, I^2]` (outputs). One array each.
#[derive(Clone, Debug, Default)]
struct PairBlock {
    len: usize,
    a: Vec<u32>,
    b: Vec<u32>,
    dx: Vec<f64>,
    dy: Vec<f64>,
    dz: Vec<f64>,
    ca: Vec<f64>,
    sa: Vec<f64>,
    va: Vec<f64>,
    cb: Vec<f64>,
    sb: Vec<f64>,
    vb: Vec<f64>,
    ab: [Vec<f64>; 5],
    ba: [Vec<f64>; 5],
}

impl PairBlock {
    fn ensure(&mut self) {
        if self.dx.len() == PAIR_BLOCK {
            return;
        }
        for v in [
            &mut self.dx,
            &mut self.dy,
            &mut self.dz,
            &mut self.ca,
            &mut self.sa,
            &mut self.va,
            &mut self.cb,
            &mut self.sb,
            &mut self.vb,
        ] {
            v.resize(PAIR_BLOCK, 0.0);
        }
        for v in self.ab.iter_mut().chain(self.ba.iter_mut()) {
            v.resize(PAIR_BLOCK, 0.0);
        }
        self.a.resize(PAIR_BLOCK, 0);
        self.b.resize(PAIR_BLOCK, 0);
    }

    /// Fill the block with the pairs (a, b), a < b, of `agents` from pair `(a, b)` on, row
    /// after row, leaving out pairs of agents with the same id; returns where to go on from.
    fn fill(&mut self, agents: &[Kinematics], (mut a, mut b): (usize, usize)) -> (usize, usize) {
        let n = agents.len();
        let (ia, ib) = (&mut self.a[..PAIR_BLOCK], &mut self.b[..PAIR_BLOCK]);
        let (dx, dy, dz) = (
            &mut self.dx[..PAIR_BLOCK],
            &mut self.dy[..PAIR_BLOCK],
            &mut self.dz[..PAIR_BLOCK],
        );
        let (ca, sa, va) = (
            &mut self.ca[..PAIR_BLOCK],
            &mut self.sa[..PAIR_BLOCK],
            &mut self.va[..PAIR_BLOCK],
        );
        let (cb, sb, vb) = (
            &mut self.cb[..PAIR_BLOCK],
            &mut self.sb[..PAIR_BLOCK],
            &mut self.vb[..PAIR_BLOCK],
        );
        let mut q = 0;
        while a < n {
            let ka = &agents[a];
            let (ida, pa) = (ka.id, ka.pos);
            let (c, s, v) = (ka.cos_phi, ka.sin_phi, ka.speed);
            for kb in &agents[b.min(n)..] {
                if q >= PAIR_BLOCK {
                    self.len = q;
                    return (a, b);
                }
                if kb.id != ida {
                    ia[q] = a as u32;
                    ib[q] = b as u32;
                    dx[q] = kb.pos.x - pa.x;
                    dy[q] = kb.pos.y - pa.y;
                    dz[q] = kb.pos.z - pa.z;
                    ca[q] = c;
                    sa[q] = s;
                    va[q] = v;
                    cb[q] = kb.cos_phi;
                    sb[q] = kb.sin_phi;
                    vb[q] = kb.speed;
                    q += 1;
                }
                b += 1;
            }
            a += 1;
            b = a + 1;
        }
        self.len = q;
        (a, b)
    }

    /// The terms of the chosen candidate in pair q, direction `ab` or `ba`.
    #[inline(always)]
    fn terms(&self, ab: bool, q: usize) -> PairTerms {
        let t = if ab { &self.ab } else { &self.ba };
        PairTerms {
            dphi_ali: t[0][q],
            dphi_att: t[1][q],
            dv: t[2][q],
            dvz: t[3][q],
        }
    }

    /// The loaded length rounded up to [`LANES`].
    fn padded(&self) -> usize {
        padded(self.len)
    }

    /// Both directions of the loaded pairs in `lanes`.
    #[inline(always)]
    fn lane_loop(&mut self, k: &Consts, lanes: Range<usize>) {
        let l = lanes;
        let (dx, dy, dz) = (
            &self.dx[l.clone()],
            &self.dy[l.clone()],
            &self.dz[l.clone()],
        );
        let inputs = [&self.ca, &self.sa, &self.va, &self.cb, &self.sb, &self.vb];
        both_directions_into(
            k,
            |q| (dx[q], dy[q], dz[q]),
            |_| (k.g_ali, k.g_att),
            inputs.map(|v| &v[l.clone()]),
            [&mut self.ab, &mut self.ba],
            l,
        );
    }

    /// Eight lanes at a time, in [`eight_lane_steps`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
    unsafe fn compute_avx512(&mut self, k: &Consts) {
        eight_lane_steps(
            self.padded(),
            #[inline(always)]
            |lanes| self.lane_loop(k, lanes),
        );
    }

    /// The four-lane copy of [`PairBlock::lane_loop`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn lane_loop_avx2(&mut self, k: &Consts, lanes: Range<usize>) {
        self.lane_loop(k, lanes);
    }

    /// [`PairBlock::lane_loop`] over the loaded pairs in the given copy, which the CPU must run
    /// ([`Simd::detect`]).
    fn compute(&mut self, k: &Consts, simd: Simd) {
        let m = self.padded();
        match simd {
            // SAFETY: `simd` is `Simd::detect()` or one of `Simd::available()`.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { self.compute_avx512(k) },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { self.lane_loop_avx2(k, 0..m) },
            _ => self.lane_loop(k, 0..m),
        }
    }
}

/// [`shared`] once per pair, then [`terms`] for a looking at b and, with [`Shared::reversed`],
/// for b looking at a, with the separation `sep(q)` = b - a and the gains `gains(q)` of pair q.
/// Branch-free; every output a parameter of its own, so that the compiler knows they do not
/// overlap and vectorises the loop over the pairs without alias checks.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
pub(crate) fn both_directions(
    k: &Consts,
    sep: impl Fn(usize) -> (f64, f64, f64),
    gains: impl Fn(usize) -> (f64, f64),
    [ca, sa, va, cb, sb, vb]: [&[f64]; 6],
    ab0: &mut [f64],
    ab1: &mut [f64],
    ab2: &mut [f64],
    ab3: &mut [f64],
    ab4: &mut [f64],
    ba0: &mut [f64],
    ba1: &mut [f64],
    ba2: &mut [f64],
    ba3: &mut [f64],
    ba4: &mut [f64],
) {
    let m = ca.len();
    let (sa, va, cb, sb, vb) = (&sa[..m], &va[..m], &cb[..m], &sb[..m], &vb[..m]);
    let (ab0, ab1, ab2, ab3, ab4) = (
        &mut ab0[..m],
        &mut ab1[..m],
        &mut ab2[..m],
        &mut ab3[..m],
        &mut ab4[..m],
    );
    let (ba0, ba1, ba2, ba3, ba4) = (
        &mut ba0[..m],
        &mut ba1[..m],
        &mut ba2[..m],
        &mut ba3[..m],
        &mut ba4[..m],
    );
    for q in 0..m {
        let (dx, dy, dz) = sep(q);
        let h = shared(k, dx, dy, dz);
        let oa = Own {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            c: ca[q],
            s: sa[q],
            speed: va[q],
        };
        let g = gains(q);
        let t = terms(&oa, k, g, &h, cb[q], sb[q]);
        ab0[q] = t.0;
        ab1[q] = t.1;
        ab2[q] = t.2;
        ab3[q] = t.3;
        ab4[q] = t.4;
        let ob = Own {
            x: 0.0,
            y: 0.0,
            z: 0.0,
            c: cb[q],
            s: sb[q],
            speed: vb[q],
        };
        let u = terms(&ob, k, g, &h.reversed(dz), ca[q], sa[q]);
        ba0[q] = u.0;
        ba1[q] = u.1;
        ba2[q] = u.2;
        ba3[q] = u.3;
        ba4[q] = u.4;
    }
}

/// [`both_directions`] into the lanes `at` of the outputs, `[ab, ba]`, one array per quantity
/// (`[dphi_ali, dphi_att, dv, dvz, I^2]`): each cut to its own parameter, so that the compiler
/// knows they do not overlap.
#[inline(always)]
pub(crate) fn both_directions_into(
    k: &Consts,
    sep: impl Fn(usize) -> (f64, f64, f64),
    gains: impl Fn(usize) -> (f64, f64),
    inputs: [&[f64]; 6],
    [ab, ba]: [&mut [Vec<f64>; 5]; 2],
    at: Range<usize>,
) {
    let [ab0, ab1, ab2, ab3, ab4] = ab;
    let [ba0, ba1, ba2, ba3, ba4] = ba;
    both_directions(
        k,
        sep,
        gains,
        inputs,
        &mut ab0[at.clone()],
        &mut ab1[at.clone()],
        &mut ab2[at.clone()],
        &mut ab3[at.clone()],
        &mut ab4[at.clone()],
        &mut ba0[at.clone()],
        &mut ba1[at.clone()],
        &mut ba2[at.clone()],
        &mut ba3[at.clone()],
        &mut ba4[at],
    );
}

/// Whether a candidate of influence `isq` and id `id` ranks before the current k-th `(t, t_id)`
/// ([`TopK::offer`]'s rule: larger `I^2` first, ties to the lower id; a non-finite influence
/// never ranks). While fewer than k are kept the k-th is `(-inf, u32::MAX)`.
#[inline(always)]
fn beats(isq: f64, id: u32, (t, t_id): (f64, u32)) -> bool {
    isq <= f64::MAX && (isq > t || (isq == t && id < t_id))
}

/// The largest k whose whole-swarm selection keeps its places in a fixed row per agent
/// ([`place`]) instead of in the agents' `TopK`s.
const PLACES_MAX: usize = 4;

/// Put candidate `c`, which beats the k-th of `row` (an agent's K places, most influential
/// first, `taken` of them taken), in its place: in at the end of the taken (or at the last if all
/// are), then up past every one it beats. `TopK::insert`'s rule on a row of fixed length.
/// Returns the new k-th to beat.
#[inline(always)]
fn place<const K: usize>(row: &mut [Chosen; K], taken: &mut u32, c: Chosen) -> (f64, u32) {
    let mut at = (*taken as usize).min(K - 1);
    *taken = (*taken + 1).min(K as u32);
    while at > 0
        && beats(
            c.influence_sq,
            c.id,
            (row[at - 1].influence_sq, row[at - 1].id),
        )
    {
        row[at] = row[at - 1];
        at -= 1;
    }
    row[at] = c;
    if *taken as usize == K {
        (row[K - 1].influence_sq, row[K - 1].id)
    } else {
        open_kth(K)
    }
}

/// The k-th before any is kept: every finite influence beats it (none when k = 0).
#[inline(always)]
fn open_kth(k: usize) -> (f64, u32) {
    if k == 0 {
        (f64::INFINITY, 0)
    } else {
        (f64::NEG_INFINITY, u32::MAX)
    }
}

/// The fewest candidates whose selection looks at them [`LANES`] at a time ([`Lanes::select`]).
const SCREEN_FROM: usize = 32;

/// Candidate j of a decision's selection ([`Lanes::select`]): kept among `picked` (the indices
/// of the kept, ranked) if it is not `own_id` and beats the current k-th `kth`, which is then
/// updated. In at the end, then up past every kept one it beats: k is small, and `Vec::insert`
/// would call `memmove` for each keep.
#[inline(always)]
fn pick(
    isq: &[f64],
    peers: &[Kinematics],
    own_id: u32,
    k: usize,
    picked: &mut Vec<usize>,
    j: usize,
    kth: &mut (f64, u32),
) {
    let id = |j: usize| peers[j].id;
    if !beats(isq[j], id(j), *kth) || id(j) == own_id {
        return;
    }
    if picked.len() == k {
        picked.pop();
    }
    picked.push(j);
    let mut at = picked.len() - 1;
    while at > 0 && beats(isq[j], id(j), (isq[picked[at - 1]], id(picked[at - 1]))) {
        picked[at] = picked[at - 1];
        at -= 1;
    }
    picked[at] = j;
    if picked.len() == k {
        let last = picked[k - 1];
        *kth = (isq[last], id(last));
    }
}

/// One lane step of a decision: [`each_candidate`] of the `W` candidates from `at` on, their
/// positions and courses read from `peers` straight into lanes (where `at + W` passes the last
/// candidate, the last is read again into the lanes left over, whose results are never read),
/// the results into the outputs' lanes `at..at + W`. The lanes are built in registers from
/// the candidates' records: copied first into one array a field and read back from there, an
/// agent's decision among 9 others took about 15 % longer (docs/engine.md, "Lanes built from the
/// candidates' records").
#[inline(always)]
fn step_from<const W: usize>(
    o: &Own,
    k: &Consts,
    peers: &[Kinematics],
    at: usize,
    [ali, att, dv, dvz, isq]: [&mut [f64]; 5],
) {
    let last = peers.len() - 1;
    let q: [&Kinematics; W] = std::array::from_fn(|l| &peers[(at + l).min(last)]);
    let x = q.map(|j| j.pos.x);
    let y = q.map(|j| j.pos.y);
    let z = q.map(|j| j.pos.z);
    let c = q.map(|j| j.cos_phi);
    let s = q.map(|j| j.sin_phi);
    let l = at..at + W;
    each_candidate(
        o,
        k,
        [&x, &y, &z, &c, &s],
        &mut ali[l.clone()],
        &mut att[l.clone()],
        &mut dv[l.clone()],
        &mut dvz[l.clone()],
        &mut isq[l],
    );
}

/// [`pair`] of every candidate, from the candidates' lanes `[x, y, z, cos phi, sin phi]` into
/// the outputs' (all of the inputs' length). Every output a parameter of its own, so that the
/// compiler knows they do not overlap the inputs or each other and vectorises the loop without
/// checking that at run time.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn each_candidate(
    o: &Own,
    k: &Consts,
    [x, y, z, c, s]: [&[f64]; 5],
    ali: &mut [f64],
    att: &mut [f64],
    dv: &mut [f64],
    dvz: &mut [f64],
    isq: &mut [f64],
) {
    let len = x.len();
    let (y, z, c, s) = (&y[..len], &z[..len], &c[..len], &s[..len]);
    let (ali, att, dv, dvz, isq) = (
        &mut ali[..len],
        &mut att[..len],
        &mut dv[..len],
        &mut dvz[..len],
        &mut isq[..len],
    );
    for j in 0..len {
        let t = pair(o, k, x[j], y[j], z[j], c[j], s[j]);
        ali[j] = t.0;
        att[j] = t.1;
        dv[j] = t.2;
        dvz[j] = t.3;
        isq[j] = t.4;
    }
}

impl Lanes {
    /// Make room for the terms of `n` candidates, padded to [`LANES`]; the arrays grow to the
    /// largest set seen and never shrink, so a thread's scratch stops allocating after its
    /// first decisions.
    fn ensure(&mut self, n: usize) {
        let lanes = padded(n);
        if self.ali.len() < lanes {
            for v in [
                &mut self.ali,
                &mut self.att,
                &mut self.dv,
                &mut self.dvz,
                &mut self.isq,
            ] {
                v.resize(lanes, 0.0);
            }
        }
    }

    /// The terms and influences of every candidate in `peers` seen by `own`, into the lanes
    /// `0..lanes` (`peers.len()` padded to [`LANES`], room made by [`Lanes::ensure`]), by the
    /// given copy of the lane loop, which the CPU must run ([`Simd::detect`]).
    fn compute(&mut self, own: &Kinematics, peers: &[Kinematics], k: &Consts, simd: Simd) {
        let o = Own {
            x: own.pos.x,
            y: own.pos.y,
            z: own.pos.z,
            c: own.cos_phi,
            s: own.sin_phi,
            speed: own.speed,
        };
        let lanes = padded(peers.len());
        match simd {
            // SAFETY: `simd` is `Simd::detect()` or one of `Simd::available()`.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { self.compute_avx512(&o, peers, k, lanes) },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { self.lane_loop_avx2(&o, peers, k, 0..lanes) },
            _ => self.lane_loop(&o, peers, k, 0..lanes),
        }
    }

    /// Eight lanes at a time, in [`eight_lane_steps`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
    unsafe fn compute_avx512(&mut self, o: &Own, peers: &[Kinematics], k: &Consts, lanes: usize) {
        eight_lane_steps(
            lanes,
            #[inline(always)]
            |l| {
                if l.len() == LANES {
                    step_from::<LANES>(o, k, peers, l.start, self.outputs());
                } else {
                    for at in l.step_by(2 * LANES) {
                        step_from::<{ 2 * LANES }>(o, k, peers, at, self.outputs());
                    }
                }
            },
        );
    }

    /// The four-lane copy of [`Lanes::lane_loop`].
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn lane_loop_avx2(
        &mut self,
        o: &Own,
        peers: &[Kinematics],
        k: &Consts,
        lanes: Range<usize>,
    ) {
        self.lane_loop(o, peers, k, lanes);
    }

    /// [`pair`] of the candidates in `lanes` (a multiple of [`LANES`] long), [`LANES`] at a time.
    #[inline(always)]
    fn lane_loop(&mut self, o: &Own, peers: &[Kinematics], k: &Consts, lanes: Range<usize>) {
        for at in lanes.step_by(LANES) {
            step_from::<LANES>(o, k, peers, at, self.outputs());
        }
    }

    /// The output arrays, each its own parameter for [`step_from`].
    #[inline(always)]
    fn outputs(&mut self) -> [&mut [f64]; 5] {
        [
            &mut self.ali,
            &mut self.att,
            &mut self.dv,
            &mut self.dvz,
            &mut self.isq,
        ]
    }

    /// The `k` most influential candidates other than `own_id` into `top`, most influential
    /// first, ties to the lower id, non-finite influences never: [`TopK::offer`]'s rule. One
    /// pass; the candidates are looked at [`LANES`] at a time, and only where one of them has an
    /// `I^2` at least the current k-th's (which beating it needs) is each compared with the k-th,
    /// and inserted among the k (k is small) when it beats it.
    fn select(&mut self, peers: &[Kinematics], own_id: u32, k: usize, top: &mut TopK) {
        let picked = &mut self.picked;
        picked.clear();
        let isq = &self.isq[..peers.len()];
        let mut kth = open_kth(k);
        let mut consider = |j, kth: &mut (f64, u32)| pick(isq, peers, own_id, k, picked, j, kth);
        if isq.len() < SCREEN_FROM {
            // A few candidates, one by one: most of them would pass the chunks' test.
            for j in 0..isq.len() {
                consider(j, &mut kth);
            }
        } else {
            let (chunks, rest) = isq.as_chunks::<LANES>();
            for (c, chunk) in chunks.iter().enumerate() {
                // `|`, not `||`: four comparisons and no branch between them.
                if chunk.iter().fold(false, |any, &q| any | (q >= kth.0)) {
                    for j in c * LANES..c * LANES + LANES {
                        consider(j, &mut kth);
                    }
                }
            }
            for j in isq.len() - rest.len()..isq.len() {
                consider(j, &mut kth);
            }
        }
        top.reset(k);
        for &j in self.picked.iter() {
            top.push_ranked(self.chosen(peers, j));
        }
    }

    /// Candidate j of `peers` with its computed terms and influence.
    #[inline(always)]
    fn chosen(&self, peers: &[Kinematics], j: usize) -> Chosen {
        Chosen {
            id: peers[j].id,
            influence_sq: self.isq[j],
            terms: PairTerms {
                dphi_ali: self.ali[j],
                dphi_att: self.att[j],
                dv: self.dv[j],
                dvz: self.dvz[j],
            },
        }
    }

    /// `own`'s chosen neighbours among `peers` (those with its id are skipped).
    pub fn choose(&mut self, own: &Kinematics, peers: &[Kinematics], p: &Params, top: &mut TopK) {
        self.choose_with(own, peers, &Consts::of(p), p.k, top);
    }

    /// [`Lanes::choose`] with the pair constants and k given. Never inlined: so every binary
    /// lays an agent's decision out alike (the extension module had it inlined into
    /// `decision::decide`, whose decision then took 4 % longer than with it apart,
    /// docs/engine.md, "The last eight lanes and the four left over in one run of code").
    #[inline(never)]
    pub(crate) fn choose_with(
        &mut self,
        own: &Kinematics,
        peers: &[Kinematics],
        k: &Consts,
        kk: usize,
        top: &mut TopK,
    ) {
        self.ensure(peers.len());
        let simd = self.copy_for(padded(peers.len()));
        self.compute(own, peers, k, simd);
        self.select(peers, own.id, kk, top);
    }

    /// Every agent's chosen neighbours among all the others: what [`Lanes::choose`] gives
    /// each, bit for bit. The unordered pairs go through the lanes a block at a time, each
    /// pair's shared part (square roots, divisions, exponentials) computed once for both
    /// directions; then each direction is offered to its observer's running selection, which
    /// rejects most with one comparison against its current k-th (and, for k up to 4, keeps the
    /// others in a row of k places of its own, copied to its `TopK` once at the end).
    pub fn choose_each(&mut self, agents: &[Kinematics], p: &Params, tops: &mut [TopK]) {
        let n = agents.len();
        assert!(tops.len() == n);
        let k = Consts::of(p);
        self.kth.clear();
        self.kth.resize(n, open_kth(p.k));
        self.pairs.ensure();
        match p.k {
            1 => self.choose_each_in_places::<1>(agents, &k, tops),
            2 => self.choose_each_in_places::<2>(agents, &k, tops),
            3 => self.choose_each_in_places::<3>(agents, &k, tops),
            4 => self.choose_each_in_places::<4>(agents, &k, tops),
            kk => {
                for top in tops.iter_mut() {
                    top.reset(kk);
                }
                let mut at = (0, 1);
                while at.0 < n {
                    at = self.pairs.fill(agents, at);
                    self.offer_block::<0>(agents, &k, kk, tops);
                }
            }
        }
    }

    /// [`Lanes::choose_each`]'s pass for k = `K`, at most [`PLACES_MAX`]: each agent's K places
    /// in a row of `places` take the candidates that beat its k-th ([`place`]), and its `TopK`
    /// is written once, at the end, from the places taken.
    fn choose_each_in_places<const K: usize>(
        &mut self,
        agents: &[Kinematics],
        k: &Consts,
        tops: &mut [TopK],
    ) {
        const { assert!(K >= 1 && K <= PLACES_MAX) };
        let n = agents.len();
        if self.places.len() < n * K {
            let free = Chosen {
                id: 0,
                influence_sq: 0.0,
                terms: PairTerms::default(),
            };
            self.places.resize(n * K, free);
        }
        self.taken.clear();
        self.taken.resize(n, 0);
        let mut at = (0, 1);
        while at.0 < n {
            at = self.pairs.fill(agents, at);
            self.offer_block::<K>(agents, k, K, tops);
        }
        let rows = self.places.chunks_exact(K).zip(&self.taken);
        for (top, (row, &taken)) in tops.iter_mut().zip(rows) {
            top.reset(K);
            for c in &row[..taken as usize] {
                top.push_ranked(*c);
            }
        }
    }

    /// Compute the loaded block of pairs and offer both directions of each, then empty it. A
    /// candidate that beats its observer's k-th goes, for `K` from 1 to [`PLACES_MAX`] (k = `K`),
    /// to the observer's row of K places ([`place`]); for `K = 0`, into its `TopK` in `tops`.
    fn offer_block<const K: usize>(
        &mut self,
        agents: &[Kinematics],
        k: &Consts,
        kk: usize,
        tops: &mut [TopK],
    ) {
        let len = self.pairs.len;
        if len == 0 {
            return;
        }
        let simd = self.copy_for(self.pairs.padded());
        self.pairs.compute(k, simd);
        let pb = &self.pairs;
        let n = agents.len();
        let kth = &mut self.kth[..n];
        // The rows and their counts, one per agent (none for `K = 0`).
        let m = if K == 0 { 0 } else { n };
        let taken = &mut self.taken[..m];
        let rows: &mut [[Chosen; K]] = match K {
            0 => &mut [],
            _ => &mut self.places[..m * K].as_chunks_mut::<K>().0[..m],
        };
        let (pa, pbb) = (&pb.a[..len], &pb.b[..len]);
        let (isq_ab, isq_ba) = (&pb.ab[4][..len], &pb.ba[4][..len]);
        let mut keep = |a: usize, c: Chosen| {
            if K == 0 {
                let top = &mut tops[a];
                top.insert(c);
                match top.chosen() {
                    kept if kept.len() == kk => (kept[kk - 1].influence_sq, kept[kk - 1].id),
                    _ => open_kth(kk),
                }
            } else {
                place(&mut rows[a], &mut taken[a], c)
            }
        };
        for q in 0..len {
            let (a, b) = (pa[q] as usize, pbb[q] as usize);
            let (id_a, id_b) = (agents[a].id, agents[b].id);
            if beats(isq_ab[q], id_b, kth[a]) {
                let c = Chosen {
                    id: id_b,
                    influence_sq: isq_ab[q],
                    terms: pb.terms(true, q),
                };
                kth[a] = keep(a, c);
            }
            if beats(isq_ba[q], id_a, kth[b]) {
                let c = Chosen {
                    id: id_a,
                    influence_sq: isq_ba[q],
                    terms: pb.terms(false, q),
                };
                kth[b] = keep(b, c);
            }
        }
        self.pairs.len = 0;
    }

    /// The copy of the lane loops to run over `lanes` lanes: the forced one, else by the CPU and
    /// the length.
    fn copy_for(&self, lanes: usize) -> Simd {
        self.simd
            .unwrap_or_else(|| Simd::detect().for_length(lanes, AVX512_FROM))
    }

    /// Run the given copy of the lane loops from now on (`None`: the default);
    /// panics unless it is one of [`Simd::available`].
    fn force(&mut self, simd: Option<Simd>) {
        assert!(
            simd.is_none_or(|s| Simd::available().contains(&s)),
            "{simd:?} is not available"
        );
        self.simd = simd;
    }
}

/// Make this thread's decisions run the given copy of the lane loops (`None`: the default, by
/// the CPU and the loop's length), for the benchmarks that time the copies side by side; panics
/// unless it is one of [`Simd::available`]. Every copy gives the same bits.
pub fn use_simd_on_this_thread(simd: Option<Simd>) {
    with_scratch(|lanes| lanes.force(simd));
}

thread_local! {
    static SCRATCH: RefCell<Lanes> = RefCell::new(Lanes::default());
}

/// Run `f` with this thread's scratch lanes (rayon's workers keep theirs from run to run).
pub fn with_scratch<R>(f: impl FnOnce(&mut Lanes) -> R) -> R {
    with_thread_scratch(&SCRATCH, f)
}

/// Run `f` with the scratch this thread keeps in `key`, which grows once and is then reused.
pub(crate) fn with_thread_scratch<T: Default, R>(
    key: &'static std::thread::LocalKey<RefCell<T>>,
    f: impl FnOnce(&mut T) -> R,
) -> R {
    key.with(|s| match s.try_borrow_mut() {
        Ok(mut scratch) => f(&mut scratch),
        // Only if `f` itself asks for the same scratch again (no caller does): a fresh one keeps
        // it correct.
        Err(_) => f(&mut T::default()),
    })
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::geometry::flying as agent;
    use proptest::prelude::*;

    /// Within 1e-12 absolutely or relatively, whichever is looser.
    fn close(a: f64, b: f64) -> bool {
        a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0)
    }

    /// A distance from each family the fast path must get right: tiny, ordinary, the zero
    /// crossings of the attraction and speed profiles, where the Gaussians of the alignment
    /// and vertical terms underflow, a typical radio range, astronomically far.
    fn distance() -> impl Strategy<Value = f64> {
        prop_oneof![
            1e-9..1e-3f64,
            0.0..40.0f64,
            Just(3.0),
            Just(3.5),
            80.0..83.0f64,
            134.0..138.0f64,
            Just(25.0),
            1e3..1e9f64,
            1e12..1e150f64,
        ]
    }

    fn peer() -> impl Strategy<Value = (f64, f64, f64, f64, f64, f64)> {
        (
            distance(),
            -4.0..4.0f64,
            prop_oneof![Just(0.0), -1.0..1.0f64, -1e3..1e3f64],
            -4.0..4.0f64,
            prop_oneof![Just(0.0), Just(0.01), 0.0..3.0f64],
            -4.0..4.0f64,
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(3000))]

        /// Every candidate's four terms and influence, fast path against `pair_terms` and
        /// `influence_squared` on one pair at a time.
        #[test]
        fn every_candidates_terms_match_the_straightforward_path(
            own_v in prop_oneof![Just(0.0), 0.0..3.0f64],
            own_phi in -4.0..4.0f64,
            own_z in prop_oneof![Just(10.0), -1e6..1e6f64],
            peers in prop::collection::vec(peer(), 0..13),
            twin in any::<bool>(),
        ) {
            use crate::geometry::relative_geometry;
            use crate::interaction::pair_terms;
            use crate::neighbors::influence_squared;
            let p = Params::default();
            let s = Scales::of(&p);
            let own = agent(0, 3.0, -1.0, own_z, own_phi, own_v);
            let mut cands: Vec<Kinematics> = peers.iter().enumerate()
                .map(|(n, &(d, bearing, dz, phi, v, phi_r))| {
                    let mut j = agent(n as u32 + 1, 3.0 + d * bearing.cos(), -1.0 + d * bearing.sin(),
                                      own_z + dz, phi, v);
                    j.phi_r = phi_r;
                    j
                })
                .collect();
            if twin {
                let mut t = own;
                t.id = 99;
                cands.push(t);
            }
            let mut lanes = Lanes::default();
            lanes.ensure(cands.len());
            lanes.compute(&own, &cands, &Consts::of(&p), Simd::detect());
            for (n, j) in cands.iter().enumerate() {
                let t = pair_terms(&relative_geometry(&own, j, &s), &p, &s);
                let q = influence_squared(&t, own.speed);
                for (fast, slow) in [(lanes.ali[n], t.dphi_ali), (lanes.att[n], t.dphi_att),
                                     (lanes.dv[n], t.dv), (lanes.dvz[n], t.dvz), (lanes.isq[n], q)] {
                    prop_assert!(close(fast, slow) || (fast.is_nan() && slow.is_nan()),
                        "candidate {n}: fast {fast:e} reference {slow:e}");
                }
            }
        }

        #[test]
        fn every_copy_of_the_lane_loop_gives_the_same_bits(
            pts in prop::collection::vec(
                (-1e4..1e4f64, -1e4..1e4f64, -50.0..50.0f64, -4.0..4.0f64, 0.0..2.0f64), 1..20),
        ) {
            let p = Params::default();
            let peers: Vec<Kinematics> = pts.iter().enumerate()
                .map(|(n, &(x, y, z, phi, v))| agent(n as u32 + 1, x / 100.0, y / 100.0, z, phi, v))
                .collect();
            let own = agent(0, 0.5, -0.2, 1.0, 0.3, 1.0);
            let mut a = Lanes::default();
            a.ensure(peers.len());
            a.compute(&own, &peers, &Consts::of(&p), Simd::Baseline);
            for simd in Simd::available() {
                let mut b = a.clone();
                // No output left from the baseline's pass: a lane a copy skipped shows.
                for v in [&mut b.ali, &mut b.att, &mut b.dv, &mut b.dvz, &mut b.isq] {
                    v.fill(f64::NAN);
                }
                b.compute(&own, &peers, &Consts::of(&p), simd);
                for (u, v) in [(&a.ali, &b.ali), (&a.att, &b.att), (&a.dv, &b.dv), (&a.dvz, &b.dvz), (&a.isq, &b.isq)] {
                    for (x, y) in u[..peers.len()].iter().zip(&v[..peers.len()]) {
                        prop_assert_eq!(x.to_bits(), y.to_bits(), "{:?}", simd);
                    }
                }
            }
        }

        /// An agent's choice is [`TopK::offer`]'s over its candidates' terms, in order, bit for
        /// bit, with few candidates and with many (those the selection screens four at a time),
        /// where many influences tie (the candidates stand on a coarse grid, some at the same
        /// point, some with the observer's id) and where some are not finite.
        #[test]
        fn the_choice_is_topk_offers_over_the_candidates(
            pts in prop::collection::vec(
                (0..4u8, 0..4u8, 0..3u8, 0..4u8, prop_oneof![Just(1.0), Just(f64::NAN)]), 0..120),
            k in 0usize..5,
            own_at in 0usize..120,
        ) {
            let p = Params { k, ..Params::default() };
            let own = agent(7, 0.0, 0.0, 10.0, 0.3, 1.0);
            let peers: Vec<Kinematics> = pts.iter().enumerate()
                .map(|(n, &(x, y, z, phi, v))| {
                    // Ids in any order, some repeated, the observer's own among them.
                    let id = if n == own_at { 7 } else { (n as u32 * 37) % 50 };
                    agent(id, f64::from(x), f64::from(y), 10.0 + f64::from(z),
                          f64::from(phi) * 1.5, v)
                })
                .collect();
            let mut lanes = Lanes::default();
            let mut top = TopK::new(k);
            lanes.choose(&own, &peers, &p, &mut top);
            let mut expected = TopK::new(k);
            for (n, j) in peers.iter().enumerate() {
                if j.id != own.id {
                    expected.offer(lanes.chosen(&peers, n));
                }
            }
            let bits = |t: &TopK| format!("{:?}", t.chosen().iter()
                .map(|c| (c.id, c.influence_sq.to_bits(), c.terms.dphi_ali.to_bits()))
                .collect::<Vec<_>>());
            prop_assert_eq!(bits(&top), bits(&expected));
        }

        /// The whole-swarm pass gives the same choices and terms, bit for bit, in every copy
        /// of its lane loop, over one block and over several (more than 23 agents).
        #[test]
        fn every_copy_of_the_swarm_pass_gives_the_same_bits(
            pts in prop::collection::vec(
                (-1e4..1e4f64, -1e4..1e4f64, -50.0..50.0f64, -4.0..4.0f64, 0.0..2.0f64), 2..40),
            k in 0usize..4,
        ) {
            let p = Params { k, ..Params::default() };
            let agents: Vec<Kinematics> = pts.iter().enumerate()
                .map(|(n, &(x, y, z, phi, v))| agent(n as u32, x / 100.0, y / 100.0, z, phi, v))
                .collect();
            let choose = |simd: Simd| {
                let mut lanes = Lanes::default();
                lanes.force(Some(simd));
                let mut tops = vec![TopK::new(k); agents.len()];
                lanes.choose_each(&agents, &p, &mut tops);
                format!("{:?}", tops.iter().map(|t| t.chosen().iter()
                    .map(|c| (c.id, c.influence_sq.to_bits(), c.terms.dphi_ali.to_bits(),
                              c.terms.dphi_att.to_bits(), c.terms.dv.to_bits(), c.terms.dvz.to_bits()))
                    .collect::<Vec<_>>()).collect::<Vec<_>>())
            };
            let baseline = choose(Simd::Baseline);
            for simd in Simd::available() {
                prop_assert_eq!(&choose(simd), &baseline, "{:?}", simd);
            }
        }
    }
}
