//! Runs side by side: [`RUNS`] independent runs of swarms of one size, one run to a SIMD lane,
//! whose whole-swarm decisions go through the fast pair path together (a sweep's runs, in
//! `engine::simulate_side_by_side`).
//!
//! Every pair (a, b) of the swarm takes [`RUNS`] neighbouring lanes, one per run, and all of them
//! go through `pair_lanes::both_directions`, each lane with its run's gains. Then each
//! observer's k places, one lane per run, held in registers, take its candidates one after the
//! other by compare-and-select, without a branch: the candidates are the same agents in every
//! run, so the lanes never diverge. Each run gets, bit for bit, what
//! [`crate::decision::decide_all`] gives it alone: the same operations on the same inputs, lane
//! by lane, and the same ranking rule ([`TopK::offer`]'s). docs/engine.md, "Runs side by side",
//! gives the measurements.

use std::cell::RefCell;

use crate::decision::own_terms_each;
use crate::geometry::Kinematics;
use crate::interaction::PairTerms;
use crate::neighbors::{Chosen, TopK};
use crate::pair_lanes::{
    both_directions_into, in_eights, with_thread_scratch, Consts, Simd, LANES,
};
use crate::params::{Params, Scales};

/// Runs per pass: one to each lane of an AVX2 vector of `f64`.
pub const RUNS: usize = 4;

/// What a place holds, lane by lane: `I^2`; the candidate's key, [`key`]: its id and where
/// its terms are, as the bits of an `f64` (only ever selected, never compared: reading it back is
/// then a move, not a conversion); and the three terms that the decision adds up over the chosen,
/// `dphi_ali + dphi_att`, `dv` and `dvz` (so that the sums read the places, not the terms' arrays
/// at the keys, one lane at a time).
const FIELDS: usize = 5;

/// A candidate's key: where its terms are (`2 q` for pair q seen by its first agent, `2 q + 1`
/// by its second) above the [`ID_BITS`] bits of its id (below [`MAX_AGENTS`]).
#[inline(always)]
fn key(slot: usize, id: usize) -> f64 {
    f64::from_bits(((slot << ID_BITS) | id) as u64)
}

/// [`key`] where `KEYS`, else +0 (a selection that keeps no key).
#[inline(always)]
fn key_if<const KEYS: bool>(slot: usize, id: usize) -> f64 {
    if KEYS {
        key(slot, id)
    } else {
        0.0
    }
}

/// The slot and the id of a [`key`].
#[inline(always)]
fn unkey(key: f64) -> (usize, u32) {
    let bits = key.to_bits();
    (
        (bits >> ID_BITS) as usize,
        (bits & ((1 << ID_BITS) - 1)) as u32,
    )
}

/// Whether the runs' decisions can go through the lanes together: the same k, and the same
/// constants of the pair terms bit for bit, except the gains `g_ali` and `g_att`, which each lane
/// carries for itself.
pub fn alike(p: [&Params; RUNS]) -> bool {
    let first = Consts::of(p[0]);
    p.iter()
        .all(|q| q.k == p[0].k && same_but_gains(&Consts::of(q), &first))
}

/// Every field of the two constants but the gains has the same bits. The destructuring names
/// every field, so that a field added to [`Consts`] cannot be forgotten here.
fn same_but_gains(x: &Consts, y: &Consts) -> bool {
    let bits = |c: &Consts| {
        let Consts {
            s:
                Scales {
                    inv_d0_ali,
                    inv_l_ali,
                    inv_d0_att,
                    inv_l_att,
                    inv_d0_v,
                    inv_l_acc,
                    inv_a_z,
                    inv_l_z,
                    inv_sigma_z,
                },
            d0_z,
            g_ali: _,
            a_ali,
            g_att: _,
            a_att,
            g_acc,
            g_z,
        } = *c;
        [
            inv_d0_ali,
            inv_l_ali,
            inv_d0_att,
            inv_l_att,
            inv_d0_v,
            inv_l_acc,
            inv_a_z,
            inv_l_z,
            inv_sigma_z,
            d0_z,
            a_ali,
            a_att,
            g_acc,
            g_z,
        ]
        .map(f64::to_bits)
    };
    bits(x) == bits(y)
}

/// The shortest longest diagonal, in lanes, for which runs side by side take the eight-lane copy
/// ([`Simd::for_length`]): with fewer agents (below 8) the four-lane copy was faster.
pub const AVX512_FROM: usize = 28;

/// The largest swarm whose runs go side by side. Its pairs' lanes take 160 N^2 bytes (16 MB at
/// 320 agents), within a server CPU's last-level cache; beyond that they no longer pay: on this
/// project's machine four runs of 400 agents side by side were as fast as one at a time, of 640
/// slower (docs/engine.md, "Runs side by side up to 320 agents").
pub const MAX_AGENTS: usize = 320;

/// The bits of a [`key`] that hold a candidate's id.
const ID_BITS: u32 = 9;
const _: () = assert!(MAX_AGENTS <= 1 << ID_BITS);
// The highest key, of the last pair seen by its second agent, fits in the 52 bits of a
// subnormal's fraction (a key is only ever moved and selected, never computed with).
const _: () = assert!((MAX_AGENTS * MAX_AGENTS) << ID_BITS < 1 << 52);

/// The largest k whose places are held in registers.
pub const MAX_K: usize = 4;

/// Every unordered pair (a, b), a < b, of the swarm, [`RUNS`] lanes each (lane `q * RUNS + r` is
/// pair q of run r), diagonal by diagonal: the pairs (a, a + d) of the d-th diagonal, for a from
/// 0 to n - d - 1, are pairs `offsets[d]` to `offsets[d] + n - d - 1`. Along a diagonal both
/// agents of the pairs follow each other, so the lane loop reads their inputs straight from the
/// agents' lanes, with nothing copied. Outputs: the terms and influence of b seen by a (`ab`)
/// and of a seen by b (`ba`), each `[dphi_ali, dphi_att, dv, dvz, I^2]`.
#[derive(Clone, Debug, Default)]
struct Pairs {
    /// Where each diagonal starts (`offsets[0]` is not used).
    offsets: Vec<usize>,
    /// Each run's `g_ali` and `g_att` in its lane, repeated along the longest diagonal.
    gains: [Vec<f64>; 2],
    /// The bits of the gains that `gains` holds: they change only when a run's schedule changes
    /// them, and are written again only then (or for another size of swarm).
    gains_held: Option<[[u64; 2]; RUNS]>,
    ab: [Vec<f64>; 5],
    ba: [Vec<f64>; 5],
    /// The eight-lane copy's leftovers ([`Pairs::tails`]).
    tails: Tails,
}

/// The last pair of every diagonal whose lanes are not a multiple of eight (an odd number of
/// pairs), gathered so that the eight-lane copy computes them in one loop of its own instead of
/// a loop's scalar remainder: each one's inputs (the separation, both agents' course and speed,
/// the gains) and outputs, [`RUNS`] lanes each, padded to a multiple of eight lanes.
#[derive(Clone, Debug, Default)]
struct Tails {
    /// The diagonals whose last pair is gathered, in order.
    of: Vec<usize>,
    /// `dx, dy, dz, g_ali, g_att`, then both agents' `cos phi, sin phi, V`.
    inputs: [Vec<f64>; 11],
    ab: [Vec<f64>; 5],
    ba: [Vec<f64>; 5],
}

impl Pairs {
    /// Ready for `n` agents with these gains: the diagonals' offsets, the gains' lanes and room
    /// for the outputs.
    fn prepare(&mut self, n: usize, gains: [(f64, f64); RUNS]) {
        if self.offsets.len() != n {
            self.offsets.clear();
            self.offsets.push(0);
            let mut at = 0;
            for d in 1..n {
                self.offsets.push(at);
                at += n - d;
            }
        }
        let m = n * (n - 1) / 2 * RUNS;
        for v in self.ab.iter_mut().chain(self.ba.iter_mut()) {
            v.resize(m, 0.0);
        }
        let held = Some(gains.map(|(a, t)| [a.to_bits(), t.to_bits()]));
        if self.gains_held != held || self.gains[0].len() != (n - 1) * RUNS {
            let lanes = [gains.map(|g| g.0), gains.map(|g| g.1)];
            for (v, lane) in self.gains.iter_mut().zip(lanes) {
                v.clear();
                v.extend(std::iter::repeat_n(lane, n - 1).flatten());
            }
            self.gains_held = held;
        }
    }

    /// Both directions of every pair, in every lane, diagonal by diagonal, from the agents'
    /// lanes (`agents[f][a]` is quantity f of agent a in every run: x, y, z, cos phi, sin phi,
    /// V). In the eight-lane copy (`eights`), each diagonal runs up to its last multiple of eight
    /// lanes ([`in_eights`]), and the last pairs of the others go through [`Pairs::tails`].
    #[inline(always)]
    fn lane_loop(&mut self, k: &Consts, agents: &[Vec<[f64; RUNS]>; 6], eights: bool) {
        let n = agents[0].len();
        let fields = agents.each_ref().map(|f| f.as_flattened());
        for d in 1..n {
            let len = (n - d) * RUNS;
            self.diagonal(k, fields, d, if eights { in_eights(len) } else { len });
        }
        if eights {
            self.tails(k, agents);
        }
    }

    /// The last pair of each diagonal with an odd number of pairs: gathered into [`Tails`],
    /// through the lane loop there, and back to the diagonal's outputs. The same inputs (the
    /// separation is the same subtraction as along the diagonal) and the same operations, so the
    /// same bits.
    #[inline(always)]
    fn tails(&mut self, k: &Consts, agents: &[Vec<[f64; RUNS]>; 6]) {
        let n = agents[0].len();
        let t = &mut self.tails;
        t.of.clear();
        t.of.extend((1..n).filter(|d| in_eights((n - d) * RUNS) < (n - d) * RUNS));
        if t.of.is_empty() {
            return;
        }
        let m = (t.of.len() * RUNS).div_ceil(2 * LANES) * 2 * LANES;
        for v in t.inputs.iter_mut().chain(&mut t.ab).chain(&mut t.ba) {
            v.resize(m, 0.0);
        }
        let [x, y, z, c, s, v] = agents;
        let (b, gains) = (n - 1, [&self.gains[0], &self.gains[1]]);
        let lanes = |i: usize| i * RUNS..i * RUNS + RUNS;
        for (i, &d) in t.of.iter().enumerate() {
            // Diagonal d's last pair is (n - 1 - d, n - 1); its gains are every pair's.
            let a = n - 1 - d;
            for (j, f) in [x, y, z].into_iter().enumerate() {
                let lane = &mut t.inputs[j][lanes(i)];
                for r in 0..RUNS {
                    lane[r] = f[b][r] - f[a][r];
                }
            }
            t.inputs[3][lanes(i)].copy_from_slice(&gains[0][..RUNS]);
            t.inputs[4][lanes(i)].copy_from_slice(&gains[1][..RUNS]);
            for (j, f) in [c, s, v].into_iter().enumerate() {
                t.inputs[5 + j][lanes(i)].copy_from_slice(&f[a]);
                t.inputs[8 + j][lanes(i)].copy_from_slice(&f[b]);
            }
        }
        // Padding: unit-distance dummies whose results are never read.
        for (j, pad) in [1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0]
            .into_iter()
            .enumerate()
        {
            t.inputs[j][t.of.len() * RUNS..].fill(pad);
        }
        let [dx, dy, dz, ga, gt, ca, sa, va, cb, sb, vb] = t.inputs.each_ref().map(|v| &v[..m]);
        both_directions_into(
            k,
            |q| (dx[q], dy[q], dz[q]),
            |q| (ga[q], gt[q]),
            [ca, sa, va, cb, sb, vb],
            [&mut t.ab, &mut t.ba],
            0..m,
        );
        for (i, &d) in t.of.iter().enumerate() {
            let at = (self.offsets[d] + n - 1 - d) * RUNS;
            for (out, tail) in self
                .ab
                .iter_mut()
                .zip(&t.ab)
                .chain(self.ba.iter_mut().zip(&t.ba))
            {
                out[at..at + RUNS].copy_from_slice(&tail[lanes(i)]);
            }
        }
    }

    /// The first `len` lanes of the d-th diagonal (`fields` are the agents' lanes, flattened).
    #[inline(always)]
    fn diagonal(&mut self, k: &Consts, fields: [&[f64]; 6], d: usize, len: usize) {
        let n = fields[0].len() / RUNS;
        let [ga, gt] = &self.gains;
        let from = self.offsets[d] * RUNS;
        let [xa, ya, za, ca, sa, va] = fields.map(|f| &f[..len]);
        // Every slice the closures read cut to `len` itself, so that the compiler knows every
        // index below `len` is in bounds and leaves no check in the vectorised loop.
        let [xb, yb, zb, cb, sb, vb] = fields.map(|f| &f[d * RUNS..n * RUNS][..len]);
        let (ga, gt) = (&ga[..len], &gt[..len]);
        both_directions_into(
            k,
            |q| (xb[q] - xa[q], yb[q] - ya[q], zb[q] - za[q]),
            |q| (ga[q], gt[q]),
            [ca, sa, va, cb, sb, vb],
            [&mut self.ab, &mut self.ba],
            from..from + len,
        );
    }

    /// Observer a's K places in every lane, its candidates offered to them one after the
    /// other ([`offer_last`]); the places stay in registers throughout.
    #[inline(always)]
    fn select<const K: usize, const KEYS: bool>(
        &self,
        n: usize,
        a: usize,
    ) -> [[[f64; RUNS]; FIELDS]; K] {
        let (ab, ba) = (run_lanes_of(&self.ab), run_lanes_of(&self.ba));
        let mut places = [EMPTY; K];
        // The candidates in the order of their ids (which [`offer_last`] needs): b < a, seen by
        // the second agent of pair (b, a), then b > a, by the first of (a, b).
        let offsets = &self.offsets[..n];
        for b in 0..a {
            let q = offsets[a - b] + b;
            offer_last(&mut places, candidate(&ba, q, key_if::<KEYS>(2 * q + 1, b)));
        }
        for b in a + 1..n {
            let q = offsets[b - a] + a;
            offer_last(&mut places, candidate(&ab, q, key_if::<KEYS>(2 * q, b)));
        }
        places
    }
}

/// Each of the five outputs of a pass, one pair's [`RUNS`] lanes at a time, all cut to the
/// first one's length, so that one bounds check of a pair's index serves the five.
#[inline(always)]
fn run_lanes_of(out: &[Vec<f64>; 5]) -> [&[[f64; RUNS]]; 5] {
    let pairs = out[0].len() / RUNS;
    out.each_ref().map(|v| &v.as_chunks::<RUNS>().0[..pairs])
}

/// Pair q's candidate in the outputs `out` of one direction, with its key, as a place holds it.
#[inline(always)]
fn candidate(out: &[&[[f64; RUNS]]; 5], q: usize, key: f64) -> [[f64; RUNS]; FIELDS] {
    let [ali, att, dv, dvz, isq] = out.map(|v| v[q]);
    let turn = std::array::from_fn(|r| ali[r] + att[r]);
    [isq, [key; RUNS], turn, dv, dvz]
}

/// An empty place: `I^2 = -inf`, which every finite influence beats, and terms +0, which
/// change no sum over the chosen.
const EMPTY: [[f64; RUNS]; FIELDS] = [
    [f64::NEG_INFINITY; RUNS],
    [0.0; RUNS],
    [0.0; RUNS],
    [0.0; RUNS],
    [0.0; RUNS],
];

/// A candidate into an observer's K ranked places, in every lane at once, by [`TopK::offer`]'s
/// rule (larger `I^2` first, ties to the lower id, a non-finite influence never), for a
/// candidate whose id is above every id the places hold: it then ranks before a place exactly
/// where its `I^2` is larger (a tie goes to the place; an empty place, `-inf`, it always beats),
/// and the places it ranks before are the last ones. Each place takes the one above it where the
/// candidate ranks before that one, the candidate where it ranks before this one only, and keeps
/// its own elsewhere; what falls off the last place is dropped. No branch: the comparisons are
/// combined with `&`, and the values chosen by selections.
#[inline(always)]
fn offer_last<const K: usize>(
    places: &mut [[[f64; RUNS]; FIELDS]; K],
    candidate: [[f64; RUNS]; FIELDS],
) {
    let isq = candidate[0];
    let mut before = [[false; RUNS]; K];
    for (place, before) in places.iter().zip(before.iter_mut()) {
        for (r, b) in before.iter_mut().enumerate() {
            *b = (isq[r] <= f64::MAX) & (isq[r] > place[0][r]);
        }
    }
    // From the last place up, so that each reads the one above it before that one changes.
    for p in (1..K).rev() {
        for f in 0..FIELDS {
            let (kept, new, above) = (places[p][f], candidate[f], places[p - 1][f]);
            let here: [f64; RUNS] =
                std::array::from_fn(|r| if before[p][r] { new[r] } else { kept[r] });
            places[p][f] =
                std::array::from_fn(|r| if before[p - 1][r] { above[r] } else { here[r] });
        }
    }
    if let Some(first) = places.first_mut() {
        for f in 0..FIELDS {
            let (kept, new) = (first[f], candidate[f]);
            first[f] = std::array::from_fn(|r| if before[0][r] { new[r] } else { kept[r] });
        }
    }
}

/// Whether the runs have the same parameters, bit for bit, wherever the terms of a decision that
/// come from the agent's own state alone read them (`arena::wall_terms_at`,
/// `arena::floor_ceiling_at`, `navigation::altitude_hold_at`), so that these terms can be
/// computed in lanes with one set of constants.
pub fn own_alike(p: [&Params; RUNS]) -> bool {
    let read = |q: &Params| {
        (
            q.arena,
            [
                q.r_a, q.l_w, q.g_w, q.e_w1, q.e_w2, q.z_min, q.z_max, q.dz_w, q.g_zw, q.g_perp,
                q.z_alt, q.a_z,
            ]
            .map(f64::to_bits),
        )
    };
    p.iter().all(|q| read(q) == read(p[0]))
}

/// Quantity `q` of every agent of the runs, agent a's in `lanes[a]`, one run to a lane.
#[inline(always)]
fn lay_out(
    lanes: &mut Vec<[f64; RUNS]>,
    agents: [&[Kinematics]; RUNS],
    q: impl Fn(&Kinematics) -> f64,
) {
    lanes.clear();
    lanes.extend((0..agents[0].len()).map(|a| std::array::from_fn(|r| q(&agents[r][a]))));
}

/// Whether the runs have the same number of agents and, in each, agent a has id a.
fn ids_are_indices(agents: [&[Kinematics]; RUNS]) -> bool {
    agents.iter().all(|run| {
        run.len() == agents[0].len() && run.iter().enumerate().all(|(a, j)| j.id as usize == a)
    })
}

/// Whether runs of `n` agents with these parameters can go side by side: at most
/// [`MAX_AGENTS`] agents, k at most [`MAX_K`], and [`alike`] parameters.
pub fn fits(n: usize, p: [&Params; RUNS]) -> bool {
    (2..=MAX_AGENTS).contains(&n) && p[0].k <= MAX_K && alike(p)
}

/// The scratch of the passes: the agents lane by lane, every pair and each agent's own terms.
#[derive(Clone, Debug, Default)]
pub struct RunLanes {
    agents: [Vec<[f64; RUNS]>; 6],
    pairs: Pairs,
    /// Each agent's terms of `finish` from its own state alone, lane by lane: the wall's
    /// attenuation and course term, `floor_ceiling + altitude_hold`; empty unless the runs share
    /// the parameters they read ([`own_alike`]).
    own: [Vec<[f64; RUNS]>; 3],
    /// Each agent's velocity over ground, lane by lane (x, y, z), and the sine of its climb
    /// angle, the vertical smoothing's (`navigation::vertical_smoothing`), with the angles it
    /// was taken of; laid out and computed where `own` is ([`RunLanes::own_lanes`]).
    vel: [Vec<[f64; RUNS]>; 3],
    climb: [Vec<[f64; RUNS]>; 2],
    /// Each agent's sums over its chosen, lane by lane, in the order of their ranks from +0:
    /// `dphi_ali + dphi_att`, `dv` and `dvz` ([`RunLanes::chosen_sums`]).
    sums: Vec<[[f64; RUNS]; 3]>,
    /// The copy of the lane loops to run; `None`: by the CPU and the loop's length.
    simd: Option<Simd>,
}

impl RunLanes {
    /// Every agent's chosen neighbours among all the others, in each of the runs: what
    /// [`crate::pair_lanes::Lanes::choose_each`] gives each run alone, bit for bit. The runs
    /// must [`fit`](fits), and in each of them agent a must have id a.
    pub fn choose_each(
        &mut self,
        agents: [&[Kinematics]; RUNS],
        p: [&Params; RUNS],
        tops: [&mut [TopK]; RUNS],
    ) {
        assert!(
            fits(agents[0].len(), p),
            "these runs cannot go side by side"
        );
        assert!(
            ids_are_indices(agents),
            "in every run, agent a must have id a"
        );
        self.choose_each_fitting(agents, p, own_alike(p), Some(tops));
    }

    /// [`RunLanes::choose_each`] of runs that the caller has found to [`fit`](fits), `alike`
    /// whether they are [`own_alike`] (`decision::decide_all_side_by_side`, whose caller asks
    /// both only when a schedule has changed a parameter). Without `tops`, the choices are kept
    /// only as [`RunLanes::chosen_sums`].
    pub(crate) fn choose_each_fitting(
        &mut self,
        agents: [&[Kinematics]; RUNS],
        p: [&Params; RUNS],
        alike: bool,
        tops: Option<[&mut [TopK]; RUNS]>,
    ) {
        let n = agents[0].len();
        // The engine's runs know agent a as id a by construction (`World::kinematics` gives
        // vehicle i id i); the public entry checks the ids, the engine's ticks do not.
        debug_assert!(
            ids_are_indices(agents),
            "in every run, agent a must have id a"
        );
        assert!(agents.iter().all(|run| run.len() == n));
        assert!(tops.iter().flatten().all(|t| t.len() == n));
        // One quantity at a time, each by its own closure: a `match` on the quantity inside the
        // loop was compiled as a jump for every number.
        let [x, y, z, c, s, v] = &mut self.agents;
        lay_out(x, agents, |j| j.pos.x);
        lay_out(y, agents, |j| j.pos.y);
        lay_out(z, agents, |j| j.pos.z);
        lay_out(c, agents, |j| j.cos_phi);
        lay_out(s, agents, |j| j.sin_phi);
        lay_out(v, agents, |j| j.speed);
        self.pairs.prepare(n, p.map(|q| (q.g_ali, q.g_att)));
        let own = alike.then_some(p[0]);
        for v in self.own.iter_mut().chain(&mut self.climb) {
            // Every element is written by `own_lane_loop`: what the last pass left is not read.
            v.resize(if own.is_some() { n } else { 0 }, [0.0; RUNS]);
        }
        if own.is_some() {
            let [vx, vy, vz] = &mut self.vel;
            lay_out(vx, agents, |j| j.vel.x);
            lay_out(vy, agents, |j| j.vel.y);
            lay_out(vz, agents, |j| j.vel.z);
        }
        let k = Consts::of(p[0]);
        match p[0].k {
            0 => self.pass::<0>(&k, own, tops),
            1 => self.pass::<1>(&k, own, tops),
            2 => self.pass::<2>(&k, own, tops),
            3 => self.pass::<3>(&k, own, tops),
            _ => self.pass::<4>(&k, own, tops),
        }
    }

    /// Agent a's sums over its chosen in every lane, in the order of their ranks from +0 (a lane
    /// with fewer chosen adds +0, which changes no such sum): `dphi_ali + dphi_att`, `dv` and
    /// `dvz` of each, as `decision::finish_given` adds them.
    pub fn chosen_sums(&self, a: usize) -> [[f64; RUNS]; 3] {
        self.sums[a]
    }

    /// Agent a's terms of `finish` from its own state alone in run r, if the last
    /// [`RunLanes::choose_each`] computed them.
    pub fn own_terms(&self, a: usize, r: usize) -> Option<[f64; 3]> {
        self.own_lanes(a)
            .map(|[att, wall, vertical, _]| [att[r], wall[r], vertical[r]])
    }

    /// Agent a's terms of `finish` from its own state alone in every lane (the wall's
    /// attenuation, its course term, `floor_ceiling + altitude_hold`) and the sine of its climb
    /// angle (`libm::sin`'s bits, the vertical smoothing's), if the last
    /// [`RunLanes::choose_each`] computed them: [`RunLanes::own_terms`] of every run at once, and
    /// the sines.
    #[inline]
    pub fn own_lanes(&self, a: usize) -> Option<[[f64; RUNS]; 4]> {
        let ([att, wall, vertical], [_, sine]) = (&self.own, &self.climb);
        (att.len() > a).then(|| [att[a], wall[a], vertical[a], sine[a]])
    }

    /// The terms of [`RunLanes::own_terms`] and the climb angles' sines for every agent in every
    /// lane, in loops the compiler vectorises: the same functions as one agent's decision, with
    /// `exp::exp` itself.
    #[inline(always)]
    fn own_lane_loop(&mut self, p: &Params) {
        let [x, y, z, c, s, _] = &self.agents;
        let m = x.len() * RUNS;
        let [vx, vy, vz] = &self.vel;
        let [att, wall, vertical] = &mut self.own;
        let [angle, sine] = &mut self.climb;
        own_terms_each(
            [x, y, z, c, s, vx, vy, vz].map(|v| &v.as_flattened()[..m]),
            p,
            [att, wall, vertical, angle, sine].map(|v| &mut v.as_flattened_mut()[..m]),
        );
    }

    /// Every pair through the lanes, every observer's selection, by the widest copy this CPU
    /// runs, and the choices into `tops` (if given) and the sums.
    fn pass<const K: usize>(
        &mut self,
        k: &Consts,
        own: Option<&Params>,
        tops: Option<[&mut [TopK]; RUNS]>,
    ) {
        // The lane loop runs once per diagonal: the longest has n - 1 pairs.
        let longest = self.agents[0].len().saturating_sub(1) * RUNS;
        let simd = self
            .simd
            .unwrap_or_else(|| Simd::detect().for_length(longest, AVX512_FROM));
        match simd {
            // SAFETY: `simd` is `Simd::detect()`'s (or AVX2, which it implies) or one of
            // `Simd::available()`.
            #[cfg(target_arch = "x86_64")]
            Simd::Avx512 => unsafe { self.pass_avx512::<K>(k, own, tops) },
            #[cfg(target_arch = "x86_64")]
            Simd::Avx2 => unsafe { self.pass_avx2::<K>(k, own, tops) },
            _ => self.pass_here::<K>(k, own, tops, false),
        }
    }

    /// The pass itself, inlined into each copy; `eights` in the eight-lane one
    /// ([`Pairs::lane_loop`]).
    #[inline(always)]
    fn pass_here<const K: usize>(
        &mut self,
        k: &Consts,
        own: Option<&Params>,
        tops: Option<[&mut [TopK]; RUNS]>,
        eights: bool,
    ) {
        self.pairs.lane_loop(k, &self.agents, eights);
        if let Some(p) = own {
            self.own_lane_loop(p);
        }
        let n = self.agents[0].len();
        self.sums.clear();
        let mut tops = tops;
        for a in 0..n {
            // The keys are read only to fill `tops`: without them, every place's key stays +0,
            // and the compiler drops its selections.
            let places = match tops {
                Some(_) => self.pairs.select::<K, true>(n, a),
                None => self.pairs.select::<K, false>(n, a),
            };
            let (ab, ba) = (&self.pairs.ab, &self.pairs.ba);
            // The terms of the candidate a place holds in lane r.
            let terms = |place: &[[f64; RUNS]; FIELDS], r: usize| {
                let (slot, id) = unkey(place[1][r]);
                let out = if slot.is_multiple_of(2) { ab } else { ba };
                let at = slot / 2 * RUNS + r;
                (id, [out[0][at], out[1][at], out[2][at], out[3][at]])
            };
            let mut sums = [[0.0; RUNS]; 3];
            // A place still empty holds +0 for its terms.
            for place in places.iter() {
                for (sum, field) in sums.iter_mut().zip(&place[2..]) {
                    for r in 0..RUNS {
                        sum[r] += field[r];
                    }
                }
            }
            self.sums.push(sums);
            let Some(tops) = tops.as_mut() else {
                continue;
            };
            for (r, run) in tops.iter_mut().enumerate() {
                let top = &mut run[a];
                top.reset(K);
                for place in places.iter().filter(|place| place[0][r].is_finite()) {
                    let (id, t) = terms(place, r);
                    top.push_ranked(Chosen {
                        id,
                        influence_sq: place[0][r],
                        terms: PairTerms {
                            dphi_ali: t[0],
                            dphi_att: t[1],
                            dv: t[2],
                            dvz: t[3],
                        },
                    });
                }
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2,fma")]
    unsafe fn pass_avx512<const K: usize>(
        &mut self,
        k: &Consts,
        own: Option<&Params>,
        tops: Option<[&mut [TopK]; RUNS]>,
    ) {
        self.pass_here::<K>(k, own, tops, true);
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn pass_avx2<const K: usize>(
        &mut self,
        k: &Consts,
        own: Option<&Params>,
        tops: Option<[&mut [TopK]; RUNS]>,
    ) {
        self.pass_here::<K>(k, own, tops, false);
    }
}

thread_local! {
    static SCRATCH: RefCell<RunLanes> = RefCell::new(RunLanes::default());
}

/// Make this thread's runs side by side and its one-run decisions
/// ([`crate::pair_lanes::use_simd_on_this_thread`]) run the given copy of the lane loops
/// (`None`: the default, by the CPU and the loop's length), for the benchmarks that time the
/// copies side by side; panics unless it is one of [`Simd::available`]. Every copy gives the
/// same bits.
pub fn use_simd_on_this_thread(simd: Option<Simd>) {
    crate::pair_lanes::use_simd_on_this_thread(simd);
    with_run_lanes(|lanes| lanes.simd = simd);
}

/// Run `f` with this thread's scratch (rayon's workers keep theirs from batch to batch).
pub fn with_run_lanes<R>(f: impl FnOnce(&mut RunLanes) -> R) -> R {
    with_thread_scratch(&SCRATCH, f)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pair_lanes::Lanes;
    use nalgebra::Vector3;
    use proptest::prelude::*;

    /// One run's choices, every bit of them.
    fn bits(tops: &[TopK]) -> Vec<Vec<[u64; 6]>> {
        tops.iter()
            .map(|t| {
                t.chosen()
                    .iter()
                    .map(|c| {
                        let t = &c.terms;
                        [
                            c.id as f64,
                            c.influence_sq,
                            t.dphi_ali,
                            t.dphi_att,
                            t.dv,
                            t.dvz,
                        ]
                        .map(f64::to_bits)
                    })
                    .collect()
            })
            .collect()
    }

    /// An agent: position (now and then astronomically far), course, speed; or, with `twin`, a copy of the agent before it (the
    /// same influence on every observer: a tie that only the ids break).
    fn agent() -> impl Strategy<Value = ([f64; 3], f64, f64, bool)> {
        (
            (
                // The last family is so far that the distance overflows: no finite influence.
                prop_oneof![8 => -30.0..30.0f64, 1 => -1e4..1e4f64, 1 => 1e155..1e160f64],
                prop_oneof![-30.0..30.0f64, -1e4..1e4f64],
                prop_oneof![Just(10.0f64), 5.0..15.0f64],
            )
                .prop_map(|(x, y, z)| [x, y, z]),
            -4.0..4.0f64,
            prop_oneof![Just(0.0), Just(0.01), 0.0..2.0f64],
            prop::bool::weighted(0.15),
        )
    }

    #[test]
    #[should_panic(expected = "agent a must have id a")]
    fn runs_whose_ids_are_not_their_indices_are_refused() {
        let spec = [
            ([0.0, 0.0, 10.0], 0.0, 1.0, false),
            ([3.0, 1.0, 10.0], 1.0, 1.0, false),
        ];
        let good = swarm(&spec);
        let mut bad = good.clone();
        bad.swap(0, 1);
        let p = Params::default();
        let mut tops: [Vec<TopK>; RUNS] = std::array::from_fn(|_| vec![TopK::new(p.k); 2]);
        RunLanes::default().choose_each(
            [&good, &good, &bad, &good],
            [&p; RUNS],
            tops.each_mut().map(|t| &mut t[..]),
        );
    }

    fn swarm(spec: &[([f64; 3], f64, f64, bool)]) -> Vec<Kinematics> {
        let mut out: Vec<Kinematics> = Vec::new();
        for (a, &(x, phi, v, twin)) in spec.iter().enumerate() {
            let mut j = match out.last() {
                Some(&last) if twin => last,
                _ => Kinematics::new(
                    0,
                    Vector3::from(x),
                    Vector3::new(v * libm::cos(phi), v * libm::sin(phi), 0.1 * phi),
                    phi,
                ),
            };
            j.id = a as u32;
            out.push(j);
        }
        out
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(500))]

        /// Four runs side by side choose, bit for bit, what each chooses alone through the
        /// whole-swarm pass: every copy of the lane loops, each run with its own gains, k from 0
        /// to [`MAX_K`], coincident agents and ties.
        #[test]
        fn side_by_side_choices_are_each_runs_own(
            // Half the cases among the small swarms of the paper, half up to the largest, whose
            // ids need every bit of the keys.
            n in prop_oneof![2usize..=33, 2usize..=MAX_AGENTS],
            specs in prop::collection::vec(prop::collection::vec(agent(), MAX_AGENTS), RUNS),
            gains in prop::collection::vec((0.0..0.5f64, 0.0..1.0f64), RUNS),
            k in 0usize..=MAX_K,
        ) {
            let runs: Vec<Vec<Kinematics>> = specs.iter().map(|s| swarm(&s[..n])).collect();
            let params: Vec<Params> = gains
                .iter()
                .map(|&(g_ali, g_att)| Params { g_ali, g_att, k, ..Params::default() })
                .collect();
            // Each run alone with its own gains, and with the gains of the run in the other
            // order's lane.
            let alone_with = |run: &[Kinematics], p: &Params| {
                let mut tops = vec![TopK::new(k); n];
                Lanes::default().choose_each(run, p, &mut tops);
                bits(&tops)
            };
            let alone: Vec<_> = runs.iter().zip(&params).map(|(run, p)| alone_with(run, p)).collect();
            let swapped: Vec<_> = runs
                .iter()
                .enumerate()
                .map(|(r, run)| alone_with(run, &params[RUNS - 1 - r]))
                .collect();
            for simd in Simd::available() {
                // One scratch for a smaller swarm first, then for these runs, then for them with
                // their gains in the other order: what one pass leaves in it never leaks into
                // the next.
                let mut lanes = RunLanes { simd: Some(simd), ..RunLanes::default() };
                let mut choose = |size: usize, order: &dyn Fn(usize) -> usize| {
                    let mut tops = vec![vec![TopK::new(k); size]; RUNS];
                    let [t0, t1, t2, t3] = &mut tops[..] else { unreachable!() };
                    lanes.choose_each(
                        std::array::from_fn(|r| &runs[r][..size]),
                        std::array::from_fn(|r| &params[order(r)]),
                        [t0, t1, t2, t3],
                    );
                    tops.iter().map(|t| bits(t)).collect::<Vec<_>>()
                };
                choose(2.max(n / 2), &|r| r);
                for (r, got) in choose(n, &|r| r).iter().enumerate() {
                    prop_assert_eq!(got, &alone[r], "run {} {:?}", r, simd);
                }
                for (r, got) in choose(n, &|r| RUNS - 1 - r).iter().enumerate() {
                    prop_assert_eq!(got, &swapped[r], "run {} with run {}'s gains {:?}", r, RUNS - 1 - r, simd);
                }
            }
        }
    }

    #[test]
    fn runs_go_side_by_side_only_when_their_pair_constants_agree() {
        let p = Params::default();
        let gains = Params {
            g_ali: 0.3,
            g_att: 0.1,
            ..p.clone()
        };
        assert!(fits(10, [&p, &gains, &p, &gains]));
        let other = Params {
            l_ali: p.l_ali * 1.5,
            ..p.clone()
        };
        assert!(!fits(10, [&p, &p, &other, &p]));
        let k = Params { k: 3, ..p.clone() };
        assert!(!fits(10, [&p, &p, &p, &k]));
        let many = Params {
            k: MAX_K + 1,
            ..p.clone()
        };
        assert!(!fits(10, [&many, &many, &many, &many]));
        assert!(!fits(MAX_AGENTS + 1, [&p, &p, &p, &p]));
        // -0 and +0 are equal numbers with different bits: the runs would not give the same bits.
        let zero = Params {
            a_att: 0.0,
            ..p.clone()
        };
        let minus = Params {
            a_att: -0.0,
            ..p.clone()
        };
        assert!(!fits(10, [&zero, &minus, &zero, &zero]));
    }
}
