//! The decision of one agent (docs/model.md sections 3 and 6): own state, the peers it knows, the
//! intruders it sees and the parameters give its command and its chosen neighbours.
//!
//! This is the one function that both the batch engine and every agent process call: whatever
//! runs it, the same inputs give the same bits. [`decide`] and [`decide_all`] take the fast pair
//! path (`pair_lanes.rs`); [`decide_reference`] and [`decide_all_reference`] are the
//! straightforward one, one pair at a time, kept as the reference the fast path is tested and
//! timed against.

use nalgebra::Vector3;

use crate::arena::{floor_ceiling, floor_ceiling_at, wall_terms, wall_terms_at};
use crate::exp::exp;
#[cfg(test)]
use crate::geometry::relative_geometry;
use crate::geometry::{Kinematics, Separation};
#[cfg(test)]
use crate::interaction::pair_terms;
use crate::interaction::{terms_with, Profiles};
use crate::intruder::{avoidance_side_by_side, intruder_climb, intruder_course};
use crate::navigation::{
    altitude_hold, altitude_hold_at, climb_angle_at, course_target, vertical_smoothing,
};
#[cfg(test)]
use crate::neighbors::influence;
use crate::neighbors::{influence_squared, Chosen, TopK};
use crate::pair_lanes::{with_scratch, with_thread_scratch, Consts};
use crate::params::{Params, Scales};
use crate::rng::{Purpose, Stream};
use crate::run_lanes::{with_run_lanes, RUNS};
use crate::trig::sin_each;
use crate::ziggurat;

/// The command vector of one control tick (the paper's `(v_i, v_i^z, omega_i)`), and the
/// unclamped totals it came from.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Decision {
    /// Turn rate of the course reference, `clamp(dphi, -omega_max, omega_max)`.
    pub omega: f64,
    /// Horizontal speed, `clamp(V0 + dv, V_min, V_max)`.
    pub v_cmd: f64,
    /// Climb rate, `clamp(dvz, -vz_max, vz_max)`.
    pub vz_cmd: f64,
    pub dphi: f64,
    pub dv: f64,
    pub dvz: f64,
}

/// The three decision noises `(n_phi, n_v, n_z)` of agent `id` at control tick `tick`.
pub fn decision_noise(seed: u64, id: u32, tick: u64, p: &Params) -> [f64; 3] {
    decision_noise_in(noise_stream(seed, id), tick, p)
}

/// The stream of agent `id`'s decision noises, for [`decision_noise_in`].
pub fn noise_stream(seed: u64, id: u32) -> Stream {
    Stream::of(seed, Purpose::Noise, id, 0)
}

/// [`decision_noise`] from the agent's [`noise_stream`], which a caller drawing at every tick
/// keeps.
#[inline]
pub fn decision_noise_in(stream: Stream, tick: u64, p: &Params) -> [f64; 3] {
    if noises_off(p) {
        return [0.0; 3];
    }
    scaled(noise_scales(p), stream.at(tick).normal3())
}

/// [`decision_noise_in`] of every stream at tick `tick`, in order, into `out` (cleared first):
/// the noises of a tick's agents, with the parameters' test and the ziggurat's tables taken once
/// for the tick instead of once for each agent.
pub fn decision_noises_into(streams: &[Stream], tick: u64, p: &Params, out: &mut Vec<[f64; 3]>) {
    out.clear();
    if noises_off(p) {
        out.resize(streams.len(), [0.0; 3]);
        return;
    }
    let (t, n) = (&*ziggurat::TABLES, noise_scales(p));
    out.extend(
        streams
            .iter()
            .map(|s| scaled(n, s.at(tick).normal3_from(t))),
    );
}

/// The decision noises' scales `(n_phi, n_v, n_z)`.
#[inline(always)]
fn noise_scales(p: &Params) -> [f64; 3] {
    [p.n_phi, p.n_v, p.n_z]
}

/// Whether every decision noise is off: then none is drawn, and each is +0.
#[inline(always)]
fn noises_off(p: &Params) -> bool {
    noise_scales(p) == [0.0; 3]
}

/// Three standard normals scaled by the decision noises' scales `n`.
#[inline(always)]
fn scaled(n: [f64; 3], [a, b, c]: [f64; 3]) -> [f64; 3] {
    [n[0] * a, n[1] * b, n[2] * c]
}

/// Which code computes the pair terms and chooses the neighbours. Both give the same choices and
/// terms within the bounds of `docs/engine.md`; only [`PairPath::Fast`] is used by the engine
/// and the agent processes (which must agree bit for bit), the other is there to compare with.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum PairPath {
    /// Structure of arrays, vectorised lane loop, one-pass top-k (`pair_lanes.rs`).
    #[default]
    Fast,
    /// One pair at a time through `geometry`, `interaction` and `neighbors`, as docs/model.md reads.
    Reference,
}

/// Decide. `peers` may contain `own` itself (it is skipped by id); `top` receives the chosen
/// neighbours and is reused between calls so that the step loop does not allocate (nor does
/// the fast path's per-thread scratch, once it has grown to the largest set of peers).
pub fn decide(
    own: &Kinematics,
    peers: &[Kinematics],
    intruders: &[Vector3<f64>],
    noise: [f64; 3],
    p: &Params,
    top: &mut TopK,
) -> Decision {
    // The terms of the agent's own state first: they do not wait for the pairs, so the CPU
    // works them out while the pair loops' long chains of dependent operations run.
    let (given, steering) = (own_terms(own, p), steering_terms(own, p));
    let k = Consts::of(p);
    with_scratch(|lanes| lanes.choose_with(own, peers, &k, p.k, top));
    finish_steered(own, top, intruders, noise, p, given, steering)
}

/// [`decide`] through the given pair path.
pub fn decide_with(
    path: PairPath,
    own: &Kinematics,
    peers: &[Kinematics],
    intruders: &[Vector3<f64>],
    noise: [f64; 3],
    p: &Params,
    top: &mut TopK,
) -> Decision {
    match path {
        PairPath::Fast => decide(own, peers, intruders, noise, p, top),
        PairPath::Reference => decide_reference(own, peers, intruders, noise, p, top),
    }
}

/// [`decide`] through the straightforward pair path: each candidate's separation, profiles and
/// terms one after the other, offered to [`TopK`].
pub fn decide_reference(
    own: &Kinematics,
    peers: &[Kinematics],
    intruders: &[Vector3<f64>],
    noise: [f64; 3],
    p: &Params,
    top: &mut TopK,
) -> Decision {
    top.reset(p.k);
    let s = Scales::of(p);
    for j in peers {
        if j.id == own.id {
            continue;
        }
        let sep = Separation::between(&own.pos, &j.pos, &s);
        let terms = terms_with(&sep.seen_by(own, j), &Profiles::of(sep.d, sep.dz, p, &s), p);
        top.offer(Chosen {
            id: j.id,
            influence_sq: influence_squared(&terms, own.speed),
            terms,
        });
    }
    finish(own, top, intruders, noise, p)
}

/// Every agent's decision when each knows all the others exactly as they are (a perfect link):
/// what [`decide`] gives for each agent with all the others as peers, bit for bit (each pair's
/// shared part is computed once in the lanes for both directions, `Lanes::choose_each`).
pub fn decide_all(
    agents: &[Kinematics],
    intruders: &[Vector3<f64>],
    noises: &[[f64; 3]],
    p: &Params,
    tops: &mut [TopK],
    out: &mut [Decision],
) {
    assert!(
        noises.len() == agents.len() && tops.len() == agents.len() && out.len() == agents.len()
    );
    with_scratch(|lanes| lanes.choose_each(agents, p, tops));
    // In an arena, where no more than one intruder is in flight and there is no course target,
    // the agents' own terms come from one lane loop over them and four decisions are finished at
    // a time, as runs side by side finish theirs across runs; the last one to three alone.
    // Without the arena's wall terms the lanes cost about what they save (docs/engine.md, "One
    // run's decisions finished four at a time").
    if !p.arena || intruders.len() > 1 || p.g_nav != 0.0 || agents.len() < RUNS {
        for (a, (own, top)) in agents.iter().zip(tops.iter()).enumerate() {
            out[a] = finish(own, top, intruders, noises[a], p);
        }
        return;
    }
    with_thread_scratch(&OWN, |own| {
        own.compute(agents, p);
        let bounds = LaneBounds::of([p; RUNS]);
        let four_at_a_time = agents.len() / RUNS * RUNS;
        let groups = agents
            .as_chunks::<RUNS>()
            .0
            .iter()
            .zip(tops.as_chunks::<RUNS>().0)
            .zip(noises.as_chunks::<RUNS>().0)
            .zip(out.as_chunks_mut::<RUNS>().0);
        let own_lanes = fours(&own.sine)
            .iter()
            .zip(fours(&own.att))
            .zip(fours(&own.wall))
            .zip(fours(&own.vertical));
        for ((((agents, tops), noise), d), (((sine, att), wall), vertical)) in groups.zip(own_lanes)
        {
            let sums = tops.each_ref().map(chosen_sums);
            finish_side_by_side(
                agents.each_ref(),
                [0, 1, 2].map(|t| sums.map(|s| s[t])),
                *sine,
                [intruders; RUNS],
                *noise,
                [p; RUNS],
                &bounds,
                [*att, *wall, *vertical],
                d.each_mut(),
            );
        }
        for a in four_at_a_time..agents.len() {
            let given = [own.att[a], own.wall[a], own.vertical[a]];
            out[a] = finish_given(&agents[a], &tops[a], intruders, noises[a], p, given);
        }
    });
}

/// The own terms of each of a set of agents and the sines of their climb angles, with the
/// functions of one agent's decision (`own_terms`, `vertical_smoothing`) given `exp::exp`, which
/// is what `exp::exp1` runs, and the sines four at a time with `libm`'s bits: from `[x, y, z, cos
/// phi, sin phi, vx, vy, vz]`, one slice per quantity, into `[attenuation, wall, vertical, climb
/// angle, its sine]`, all of one length. Branch-free but for the arena's test, so that the
/// compiler vectorises each loop over the agents (one run's, [`decide_all`], or four runs' lane by
/// lane, `RunLanes::own_lane_loop`).
#[inline(always)]
pub(crate) fn own_terms_each(
    [x, y, z, c, s, vx, vy, vz]: [&[f64]; 8],
    p: &Params,
    [att, wall, vertical, angle, sine]: [&mut [f64]; 5],
) {
    let m = x.len();
    let (y, z, c, s) = (&y[..m], &z[..m], &c[..m], &s[..m]);
    let (att, wall, vertical) = (&mut att[..m], &mut wall[..m], &mut vertical[..m]);
    if p.arena {
        for e in 0..m {
            (att[e], wall[e]) = wall_terms_at(x[e], y[e], c[e], s[e], p, exp);
            vertical[e] = floor_ceiling_at(z[e], p, exp) + altitude_hold_at(z[e], p, exp);
        }
    } else {
        for e in 0..m {
            (att[e], wall[e]) = (1.0, 0.0);
            vertical[e] = 0.0 + altitude_hold_at(z[e], p, exp);
        }
    }
    let (vx, vy, vz) = (&vx[..m], &vy[..m], &vz[..m]);
    let angle = &mut angle[..m];
    for e in 0..m {
        angle[e] = climb_angle_at(vx[e], vy[e], vz[e]);
    }
    sin_each(angle, &mut sine[..m]);
}

/// `v` four at a time (what is left over, left out).
#[inline(always)]
fn fours(v: &[f64]) -> &[[f64; RUNS]] {
    v.as_chunks::<RUNS>().0
}

/// The sums over an agent's chosen, in rank order, that its decision adds up (`finish_steered`'s):
/// `[sum of dphi_ali + dphi_att, sum of dv, sum of dvz]`.
#[inline(always)]
fn chosen_sums(top: &TopK) -> [f64; 3] {
    let (mut turn, mut dv, mut dvz) = (0.0, 0.0, 0.0);
    for c in top.chosen() {
        turn += c.terms.dphi_ali + c.terms.dphi_att;
        dv += c.terms.dv;
        dvz += c.terms.dvz;
    }
    [turn, dv, dvz]
}

/// One run's agents as [`decide_all`] finishes them four at a time: their own terms (the wall's
/// attenuation and turn; the floor, ceiling and altitude hold's climb) and their climb angles'
/// sines, from one lane loop over the agents with the functions of one agent's decision, as runs
/// side by side compute them across runs (`RunLanes::own_lane_loop`). Grows once, then reused.
#[derive(Default)]
struct OwnLanes {
    /// `x, y, z, cos phi, sin phi, vx, vy, vz` of each agent.
    input: [Vec<f64>; 8],
    att: Vec<f64>,
    wall: Vec<f64>,
    vertical: Vec<f64>,
    angle: Vec<f64>,
    sine: Vec<f64>,
}

thread_local! {
    static OWN: std::cell::RefCell<OwnLanes> = std::cell::RefCell::new(OwnLanes::default());
}

impl OwnLanes {
    fn compute(&mut self, agents: &[Kinematics], p: &Params) {
        let n = agents.len();
        let outputs = [
            &mut self.att,
            &mut self.wall,
            &mut self.vertical,
            &mut self.angle,
            &mut self.sine,
        ];
        // Resized only when the swarm's size changes: every element is written below.
        for v in self.input.iter_mut().chain(outputs) {
            if v.len() != n {
                v.resize(n, 0.0);
            }
        }
        let [x, y, z, c, s, vx, vy, vz] = &mut self.input;
        for (a, k) in agents.iter().enumerate() {
            (x[a], y[a], z[a]) = (k.pos.x, k.pos.y, k.pos.z);
            (c[a], s[a]) = (k.cos_phi, k.sin_phi);
            (vx[a], vy[a], vz[a]) = (k.vel.x, k.vel.y, k.vel.z);
        }
        #[cfg(target_arch = "x86_64")]
        {
            use crate::pair_lanes::Simd;
            if Simd::detect() != Simd::Baseline {
                // SAFETY: the CPU has AVX2 and FMA (`Simd::detect`: both copies above the
                // baseline need them).
                return unsafe { self.lane_loop_avx2(p) };
            }
        }
        self.lane_loop(p);
    }

    /// [`OwnLanes::lane_loop`] compiled for AVX2 and FMA: the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn lane_loop_avx2(&mut self, p: &Params) {
        self.lane_loop(p);
    }

    /// [`own_terms_each`] of the laid-out agents.
    #[inline(always)]
    fn lane_loop(&mut self, p: &Params) {
        let [x, y, z, c, s, vx, vy, vz] = &self.input;
        own_terms_each(
            [x, y, z, c, s, vx, vy, vz].map(|v| &v[..]),
            p,
            [
                &mut self.att,
                &mut self.wall,
                &mut self.vertical,
                &mut self.angle,
                &mut self.sine,
            ],
        );
    }
}

/// [`decide_all`] for [`RUNS`] runs at once, one to a lane (`run_lanes.rs`): each run's
/// decisions and chosen neighbours are what [`decide_all`] gives it alone, bit for bit. The
/// runs must [`fit`](crate::run_lanes::fits), which the caller checks, and `own_alike` says
/// whether they are [`own_alike`](crate::run_lanes::own_alike) (the batch engine asks both
/// once, and again only when a schedule changes a parameter); in each of them agent a must
/// have id a. Without `tops_wanted`, `tops` may be left as they were where the decisions are
/// finished in lanes (which read the lanes' sums over the chosen instead).
#[allow(clippy::too_many_arguments)]
pub(crate) fn decide_all_side_by_side(
    agents: [&[Kinematics]; RUNS],
    intruders: [&[Vector3<f64>]; RUNS],
    noises: [&[[f64; 3]]; RUNS],
    p: [&Params; RUNS],
    own_alike: bool,
    mut tops: [&mut [TopK]; RUNS],
    tops_wanted: bool,
    out: [&mut [Decision]; RUNS],
) {
    for r in 0..RUNS {
        assert!(noises[r].len() == agents[r].len() && out[r].len() == agents[r].len());
    }
    with_run_lanes(|lanes| {
        // Where no run has more than one intruder in flight or a course target, and the own
        // terms come in lanes, each agent's four decisions are finished in lanes too.
        let in_lanes = (0..RUNS).all(|r| intruders[r].len() <= 1 && p[r].g_nav == 0.0);
        let fill =
            (tops_wanted || !in_lanes || !own_alike).then(|| tops.each_mut().map(|t| &mut **t));
        lanes.choose_each_fitting(agents, p, own_alike, fill);
        // Read where the decisions are finished in lanes: there the own terms come in lanes too.
        let bounds = (in_lanes && own_alike).then(|| LaneBounds::of(p));
        let [o0, o1, o2, o3] = out;
        // Each decision is written where it goes (an array of the four, built first, would be
        // copied by a call to `memcpy` for every agent).
        for (a, d) in o0.iter_mut().zip(o1).zip(o2).zip(o3).enumerate() {
            let (((d0, d1), d2), d3) = d;
            let own = agents.map(|run| &run[a]);
            let noise = noises.map(|run| run[a]);
            match (lanes.own_lanes(a), &bounds) {
                (Some([att, wall, vertical, sines]), Some(bounds)) => {
                    finish_side_by_side(
                        own,
                        lanes.chosen_sums(a),
                        sines,
                        intruders,
                        noise,
                        p,
                        bounds,
                        [att, wall, vertical],
                        [d0, d1, d2, d3],
                    );
                }
                _ => {
                    let given: [_; RUNS] = std::array::from_fn(|r| lanes.own_terms(a, r));
                    for (r, d) in [d0, d1, d2, d3].into_iter().enumerate() {
                        let top = &tops[r][a];
                        *d = match given[r] {
                            Some(g) => finish_given(own[r], top, intruders[r], noise[r], p[r], g),
                            None => finish(own[r], top, intruders[r], noise[r], p[r]),
                        };
                    }
                }
            }
        }
    });
}

/// [`finish_given`] of one agent in each of [`RUNS`] runs, one run to a lane, where none has
/// more than one intruder in flight or a course target (`g_nav = 0`): the bits `finish_given`
/// gives each, the same operations lane by lane (the sines of the climb angles given,
/// `RunLanes::own_lanes`; the sums over the chosen in rank order,
/// `RunLanes::chosen_sums`, a lane with fewer chosen adding zeros, which changes no sum: they
/// start at +0 and never become -0; the intruder's terms added only in the lanes that have one),
/// with the same functions for the rest; one call for the four instead of one for each.
#[allow(clippy::too_many_arguments)]
fn finish_side_by_side(
    own: [&Kinematics; RUNS],
    [turn, dv, dvz]: [[f64; RUNS]; 3],
    climb_sines: [f64; RUNS],
    intruders: [&[Vector3<f64>]; RUNS],
    noise: [[f64; 3]; RUNS],
    p: [&Params; RUNS],
    b: &LaneBounds,
    [attenuation, wall, vertical]: [[f64; RUNS]; 3],
    out: [&mut Decision; RUNS],
) {
    // `vertical_smoothing`'s product, of the sine given.
    let smoothing: [f64; RUNS] = std::array::from_fn(|r| -b.g_par[r] * climb_sines[r]);
    // The course target is +0 (`g_nav = 0`), added as `finish_given` adds it.
    let mut dphi: [f64; RUNS] = std::array::from_fn(|r| attenuation[r] * turn[r] + wall[r] + 0.0);
    let mut dvz: [f64; RUNS] = std::array::from_fn(|r| dvz[r] + (vertical[r] + smoothing[r]));
    let intruder = intruders.map(|k| k.first());
    if intruder.iter().any(Option::is_some) {
        // A lane without an intruder is given its own position for one, whose terms are not
        // used.
        let k = std::array::from_fn(|r| intruder[r].unwrap_or(&own[r].pos));
        let (course, climb) = avoidance_side_by_side(own, k, p);
        for r in (0..RUNS).filter(|&r| intruder[r].is_some()) {
            dphi[r] += course[r];
            dvz[r] += climb[r];
        }
    }
    let dphi: [f64; RUNS] = std::array::from_fn(|r| dphi[r] + noise[r][0]);
    let dv: [f64; RUNS] = std::array::from_fn(|r| dv[r] + noise[r][1]);
    let dvz: [f64; RUNS] = std::array::from_fn(|r| dvz[r] + noise[r][2]);
    for (r, out) in out.into_iter().enumerate() {
        let bounds = [b.omega_max[r], b.v0[r], b.v_min[r], b.v_max[r], b.vz_max[r]];
        *out = command_within(dphi[r], dv[r], dvz[r], bounds, within);
    }
}

/// What [`commanded`] and the vertical smoothing read of the parameters of each of [`RUNS`]
/// runs, lane by lane, taken once a tick for all the agents' [`finish_side_by_side`].
struct LaneBounds {
    g_par: [f64; RUNS],
    omega_max: [f64; RUNS],
    v0: [f64; RUNS],
    v_min: [f64; RUNS],
    v_max: [f64; RUNS],
    vz_max: [f64; RUNS],
}

impl LaneBounds {
    /// The runs' bounds; panics where `f64::clamp` would, on a lower bound above the upper
    /// one (which `Params::check` refuses).
    fn of(p: [&Params; RUNS]) -> Self {
        for q in p {
            for (lo, hi) in [
                (-q.omega_max, q.omega_max),
                (q.v_min, q.v_max),
                (-q.vz_max, q.vz_max),
            ] {
                assert!(lo <= hi, "min > max, or either was NaN: {lo} > {hi}");
            }
        }
        LaneBounds {
            g_par: p.map(|q| q.g_par),
            omega_max: p.map(|q| q.omega_max),
            v0: p.map(|q| q.v0),
            v_min: p.map(|q| q.v_min),
            v_max: p.map(|q| q.v_max),
            vz_max: p.map(|q| q.vz_max),
        }
    }
}

/// `x.clamp(lo, hi)` for bounds already checked (`lo <= hi`, [`LaneBounds::of`]): the same
/// comparisons in the same order, so the same value, NaN included, without the check.
#[inline(always)]
fn within(x: f64, lo: f64, hi: f64) -> f64 {
    let x = if x < lo { lo } else { x };
    if x > hi {
        hi
    } else {
        x
    }
}

/// [`decide_all`] through the given pair path.
pub fn decide_all_with(
    path: PairPath,
    agents: &[Kinematics],
    intruders: &[Vector3<f64>],
    noises: &[[f64; 3]],
    p: &Params,
    tops: &mut [TopK],
    out: &mut [Decision],
) {
    match path {
        PairPath::Fast => decide_all(agents, intruders, noises, p, tops, out),
        PairPath::Reference => decide_all_reference(agents, intruders, noises, p, tops, out),
    }
}

/// The straightforward [`decide_all`]: what [`decide_reference`] gives for each agent with all
/// the others as peers, bit for bit, but with the separation and the distance profiles (all the
/// square roots, divisions and exponentials) of each pair computed once for both directions.
pub fn decide_all_reference(
    agents: &[Kinematics],
    intruders: &[Vector3<f64>],
    noises: &[[f64; 3]],
    p: &Params,
    tops: &mut [TopK],
    out: &mut [Decision],
) {
    assert!(
        noises.len() == agents.len() && tops.len() == agents.len() && out.len() == agents.len()
    );
    let s = Scales::of(p);
    for top in tops.iter_mut() {
        top.reset(p.k);
    }
    for (a, i) in agents.iter().enumerate() {
        for (b, j) in agents.iter().enumerate().skip(a + 1) {
            if i.id == j.id {
                continue;
            }
            let sep = Separation::between(&i.pos, &j.pos, &s);
            let f = Profiles::of(sep.d, sep.dz, p, &s);
            let t_ij = terms_with(&sep.seen_by(i, j), &f, p);
            tops[a].offer(Chosen {
                id: j.id,
                influence_sq: influence_squared(&t_ij, i.speed),
                terms: t_ij,
            });
            let back = sep.reversed();
            let t_ji = terms_with(&back.seen_by(j, i), &f.reversed(sep.dz), p);
            tops[b].offer(Chosen {
                id: i.id,
                influence_sq: influence_squared(&t_ji, j.speed),
                terms: t_ji,
            });
        }
    }
    for (((own, top), noise), d) in agents
        .iter()
        .zip(tops.iter())
        .zip(noises)
        .zip(out.iter_mut())
    {
        *d = finish(own, top, intruders, *noise, p);
    }
}

/// The rest of a decision once the neighbours are chosen: social sums with wall attenuation,
/// arena, navigation, intruders, noise, and the clamped commands (docs/model.md section 6).
fn finish(
    own: &Kinematics,
    top: &TopK,
    intruders: &[Vector3<f64>],
    noise: [f64; 3],
    p: &Params,
) -> Decision {
    finish_given(own, top, intruders, noise, p, own_terms(own, p))
}

/// The terms of an agent's decision that come from its own state alone: the wall's attenuation
/// and course term and `floor_ceiling + altitude_hold`, as [`finish_given`] takes them.
#[inline(always)]
fn own_terms(own: &Kinematics, p: &Params) -> [f64; 3] {
    let (attenuation, wall) = wall_terms(own, p);
    let vertical = floor_ceiling(own, p) + altitude_hold(own, p);
    [attenuation, wall, vertical]
}

/// The other terms of an agent's decision from its own state alone: the course target and the
/// vertical smoothing, as [`finish_steered`] takes them.
#[inline(always)]
fn steering_terms(own: &Kinematics, p: &Params) -> [f64; 2] {
    [course_target(own, p), vertical_smoothing(own, p)]
}

/// [`finish`] with the terms that come from the agent's own state alone given: the wall's
/// attenuation and course term and `floor_ceiling + altitude_hold` (runs side by side compute
/// them in lanes, `run_lanes.rs`).
#[inline]
fn finish_given(
    own: &Kinematics,
    top: &TopK,
    intruders: &[Vector3<f64>],
    noise: [f64; 3],
    p: &Params,
    given: [f64; 3],
) -> Decision {
    finish_steered(own, top, intruders, noise, p, given, steering_terms(own, p))
}

/// [`finish_given`] with the [`steering_terms`] given too.
#[inline(always)]
fn finish_steered(
    own: &Kinematics,
    top: &TopK,
    intruders: &[Vector3<f64>],
    noise: [f64; 3],
    p: &Params,
    [attenuation, wall, vertical]: [f64; 3],
    [course, smoothing]: [f64; 2],
) -> Decision {
    let [turn, mut dv, mut dvz] = chosen_sums(top);
    let mut dphi = attenuation * turn + wall + course;
    dvz += vertical + smoothing;
    for k in intruders {
        dphi += intruder_course(own, k, p);
        dvz += intruder_climb(own, k, p);
    }
    dphi += noise[0];
    dv += noise[1];
    dvz += noise[2];
    commanded(dphi, dv, dvz, p)
}

/// The command of the unclamped totals: `omega`, `V0 + dv` and the climb rate within their
/// bounds.
#[inline(always)]
fn commanded(dphi: f64, dv: f64, dvz: f64, p: &Params) -> Decision {
    let bounds = [p.omega_max, p.v0, p.v_min, p.v_max, p.vz_max];
    command_within(dphi, dv, dvz, bounds, f64::clamp)
}

/// [`commanded`] with the bounds `[omega_max, V0, V_min, V_max, vz_max]` given and each command
/// put within its bounds by `clamp(x, lo, hi)`: `f64::clamp`, or [`within`] where the bounds
/// were checked once for many decisions ([`LaneBounds::of`]).
#[inline(always)]
fn command_within(
    dphi: f64,
    dv: f64,
    dvz: f64,
    [omega_max, v0, v_min, v_max, vz_max]: [f64; 5],
    clamp: impl Fn(f64, f64, f64) -> f64,
) -> Decision {
    Decision {
        omega: clamp(dphi, -omega_max, omega_max),
        v_cmd: clamp(v0 + dv, v_min, v_max),
        vz_cmd: clamp(dvz, -vz_max, vz_max),
        dphi,
        dv,
        dvz,
    }
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::geometry::flying as agent;
    use proptest::prelude::*;

    /// A tick's noises drawn together are each agent's own, bit for bit: with every noise on,
    /// with some off, and with none (zeros, drawing nothing), over enough ticks that draws beyond
    /// their layer's box come up.
    #[test]
    fn a_ticks_noises_drawn_together_are_each_agents_own() {
        let streams: Vec<Stream> = (0..13).map(|id| noise_stream(41, id)).collect();
        let on = Params::default();
        let some = Params {
            n_v: 0.0,
            ..on.clone()
        };
        let none = Params {
            n_phi: 0.0,
            n_v: 0.0,
            n_z: 0.0,
            ..on.clone()
        };
        let mut out = vec![[f64::NAN; 3]; 2];
        for p in [&on, &some, &none] {
            for tick in 0..400 {
                decision_noises_into(&streams, tick, p, &mut out);
                let alone: Vec<[u64; 3]> = streams
                    .iter()
                    .map(|&s| decision_noise_in(s, tick, p).map(f64::to_bits))
                    .collect();
                let together: Vec<[u64; 3]> = out.iter().map(|x| x.map(f64::to_bits)).collect();
                assert_eq!(together, alone, "tick {tick}, {p:?}");
            }
        }
    }

    #[test]
    fn test_of_five_candidates_exactly_the_k_most_influential_are_used() {
        let p = Params {
            arena: false,
            n_phi: 0.0,
            ..Params::default()
        };
        let s = Scales::of(&p);
        let own = agent(0, 0.0, 0.0, 10.0, 0.0, 1.0);
        let peers = vec![
            agent(1, 3.0, 1.0, 10.0, 0.4, 1.0),
            agent(2, -8.0, 6.0, 11.0, -1.0, 1.0),
            agent(3, 1.0, -2.0, 12.5, 2.0, 1.0),
            agent(4, 15.0, 3.0, 9.0, 0.1, 1.0),
            agent(5, 0.5, 0.4, 10.0, -0.3, 1.0),
        ];
        let mut influences: Vec<(f64, u32)> = peers
            .iter()
            .map(|j| {
                (
                    influence(
                        &pair_terms(&relative_geometry(&own, j, &s), &p, &s),
                        own.speed,
                    ),
                    j.id,
                )
            })
            .collect();
        influences.sort_by(|a, b| b.0.partial_cmp(&a.0).unwrap());
        let expected: Vec<u32> = influences.iter().take(p.k).map(|x| x.1).collect();

        let mut top = TopK::new(p.k);
        let d = decide(&own, &peers, &[], [0.0; 3], &p, &mut top);
        let chosen: Vec<u32> = top.chosen().iter().map(|c| c.id).collect();
        assert_eq!(chosen, expected);

        // Only the chosen contribute: the totals equal the sums over exactly those two.
        let sum: f64 = peers
            .iter()
            .filter(|j| expected.contains(&j.id))
            .map(|j| pair_terms(&relative_geometry(&own, j, &s), &p, &s).dv)
            .sum();
        assert!((d.dv - sum).abs() < 1e-15);

        // Every permutation of the candidates gives the same bits.
        let mut perm = peers.clone();
        for r in 0..perm.len() * 4 {
            perm.swap(r % 5, (r * 3 + 1) % 5);
            let mut t2 = TopK::new(p.k);
            let d2 = decide(&own, &perm, &[], [0.0; 3], &p, &mut t2);
            assert_eq!(d2, d);
            assert_eq!(t2.chosen(), top.chosen());
        }
    }

    #[test]
    fn test_intruder_is_never_among_the_influential() {
        let p = Params::default();
        let own = agent(0, 0.0, 0.0, 10.0, 0.0, 1.0);
        let peers = vec![
            agent(1, 20.0, 0.0, 10.0, 0.0, 1.0),
            agent(2, -20.0, 0.0, 10.0, 0.0, 1.0),
        ];
        let mut top = TopK::new(2);
        decide(
            &own,
            &peers,
            &[Vector3::new(1.0, 0.5, 10.0)],
            [0.0; 3],
            &p,
            &mut top,
        );
        let ids: Vec<u32> = top.chosen().iter().map(|c| c.id).collect();
        assert_eq!(ids.len(), 2);
        assert!(ids.contains(&1) && ids.contains(&2));
    }

    #[test]
    fn test_commands_are_clamped() {
        let p = Params {
            g_att: 50.0,
            g_acc: 50.0,
            ..Params::default()
        };
        let own = agent(0, 0.0, 0.0, 10.0, 0.0, 1.0);
        let far = agent(1, 30.0, 30.0, 14.0, 0.0, 1.0);
        let d = decide(&own, &[far], &[], [0.0; 3], &p, &mut TopK::new(2));
        assert!(d.omega.abs() <= p.omega_max && d.v_cmd <= p.v_max && d.vz_cmd.abs() <= p.vz_max);
        assert!(d.dphi.abs() > p.omega_max, "the unclamped total is kept");
    }

    fn finite_vec(scale: f64) -> impl Strategy<Value = Vector3<f64>> {
        (-scale..scale, -scale..scale, -scale..scale).prop_map(|(x, y, z)| Vector3::new(x, y, z))
    }

    fn kinematics(id: u32) -> impl Strategy<Value = Kinematics> {
        (
            finite_vec(1e6),
            prop_oneof![finite_vec(1e3), Just(Vector3::zeros())],
            -10.0..10.0f64,
        )
            .prop_map(move |(pos, vel, phi_r)| Kinematics::new(id, pos, vel, phi_r))
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(2000))]

        #[test]
        fn test_every_output_is_finite_for_every_finite_input(
            own in kinematics(0),
            peers in prop::collection::vec(kinematics(1), 0..8),
            coincident in any::<bool>(),
            intruders in prop::collection::vec(finite_vec(1e6), 0..3),
            noise in prop::array::uniform3(-10.0..10.0f64),
            arena in any::<bool>(),
            k in 1usize..5,
        ) {
            let p = Params { arena, k, ..Params::default() };
            let mut peers: Vec<Kinematics> = peers.into_iter().enumerate()
                .map(|(n, mut j)| { j.id = n as u32 + 1; j }).collect();
            if coincident {
                let mut twin = own;
                twin.id = 99;
                peers.push(twin);
            }
            let mut top = TopK::new(k);
            let d = decide(&own, &peers, &intruders, noise, &p, &mut top);
            for v in [d.omega, d.v_cmd, d.vz_cmd, d.dphi, d.dv, d.dvz] {
                prop_assert!(v.is_finite(), "{:?}", d);
            }
            prop_assert_eq!(top.chosen().len(), k.min(peers.len()));
        }

        /// Up to 40 agents: more than one block of pairs in the fast path's whole-swarm pass; k
        /// from 0 to 6: the agents' places in fixed rows (k at most 4) and in their `TopK`s.
        #[test]
        fn test_swarm_decision_equals_each_agents_decision_bit_for_bit(
            agents in prop::collection::vec(kinematics(0), 2..40),
            twins in any::<bool>(),
            level in any::<bool>(),
            arena in any::<bool>(),
            k in 0usize..7,
        ) {
            let p = Params { arena, k, ..Params::default() };
            let mut agents: Vec<Kinematics> = agents.into_iter().enumerate()
                .map(|(n, mut j)| { j.id = n as u32 * 3 + 1; j }).collect();
            if twins {
                // A horizontally coincident pair and an exactly level pair: the special cases of
                // the reversed separation and profiles.
                let mut twin = agents[0];
                twin.id = 1000;
                agents.push(twin);
                let mut same_z = agents[1];
                same_z.id = 1001;
                same_z.pos.x += 3.0;
                agents.push(same_z);
            }
            if level {
                for a in agents.iter_mut() {
                    a.pos.z = 10.0;
                }
            }
            let n = agents.len();
            let noises: Vec<[f64; 3]> = (0..n).map(|i| [i as f64 * 1e-3, -1e-3, 2e-3]).collect();
            for path in [PairPath::Fast, PairPath::Reference] {
                let mut tops = vec![TopK::new(k); n];
                let mut all = vec![Decision::default(); n];
                let intruders = [Vector3::new(1.0, 2.0, 9.0)];
                decide_all_with(path, &agents, &intruders, &noises, &p, &mut tops, &mut all);
                for (i, own) in agents.iter().enumerate() {
                    let mut top = TopK::new(k);
                    let one = decide_with(path, own, &agents, &intruders, noises[i], &p, &mut top);
                    prop_assert_eq!(format!("{:?}", one), format!("{:?}", all[i]));
                    prop_assert_eq!(top.chosen(), tops[i].chosen());
                }
            }
        }

        /// The fast path against the straightforward one on random geometries: coincident
        /// agents, zero speed, tiny and huge distances, the zero crossings of the profiles, an
        /// observer on the wall, k above the number of candidates. The chosen ids must be the
        /// same, in the same order, except across a near tie (influences within 1e-12
        /// relatively, where rounding may order them either way; counted, and rare); every
        /// chosen term and every output within 1e-12.
        #[test]
        fn test_fast_path_chooses_and_decides_as_the_straightforward_one(
            own in kinematics(0),
            peers in prop::collection::vec(kinematics(1), 0..12),
            near in prop::collection::vec(
                (prop_oneof![1e-9..1e-3f64, 0.0..30.0f64, Just(3.0), Just(3.5), 80.0..83.0f64,
                             1e3..1e12f64], -4.0..4.0f64, -3.0..3.0f64, -4.0..4.0f64, 0.0..2.0f64),
                0..8),
            twins in 0usize..3,
            on_wall in any::<bool>(),
            k in 0usize..14,
        ) {
            let p = Params { arena: on_wall, k, ..Params::default() };
            let mut own = own;
            if on_wall {
                // Exactly on the wall: rho = R_a, so r_w = 0 and A_w = 0.
                let a = own.pos.y.atan2(own.pos.x);
                own.pos.x = p.r_a * a.cos();
                own.pos.y = p.r_a * a.sin();
            }
            let mut cands: Vec<Kinematics> = peers;
            for (d, b, dz, phi, v) in near {
                let pos = own.pos + Vector3::new(d * b.cos(), d * b.sin(), dz);
                cands.push(agent(0, pos.x, pos.y, pos.z, phi, v));
            }
            for _ in 0..twins {
                cands.push(own);
            }
            for (n, j) in cands.iter_mut().enumerate() {
                j.id = n as u32 + 1;
            }
            cands.push(own); // skipped by id
            let (mut tf, mut tr) = (TopK::new(k), TopK::new(k));
            let fast = decide(&own, &cands, &[], [0.0; 3], &p, &mut tf);
            let slow = decide_reference(&own, &cands, &[], [0.0; 3], &p, &mut tr);
            let close = |a: f64, b: f64| a == b || (a - b).abs() <= 1e-12 * a.abs().max(b.abs()).max(1.0);
            let (cf, cr) = (tf.chosen(), tr.chosen());
            prop_assert_eq!(cf.len(), cr.len());
            let same_ids = cf.iter().map(|c| c.id).eq(cr.iter().map(|c| c.id));
            if !same_ids {
                // Only a near tie may order them differently: then the reference's influences
                // around the disagreement must be within 1e-12 of each other.
                let mut all: Vec<f64> = cands.iter().filter(|j| j.id != own.id).map(|j| {
                    let mut t = TopK::new(1);
                    decide_reference(&own, std::slice::from_ref(j), &[], [0.0; 3], &p, &mut t);
                    t.chosen().first().map_or(f64::NAN, |c| c.influence_sq)
                }).filter(|x| x.is_finite()).collect();
                all.sort_by(|a, b| b.partial_cmp(a).unwrap());
                let tie = all.windows(2).any(|w| close(w[0], w[1]) && w[0] != w[1]);
                prop_assert!(tie, "different choice without a near tie: {:?} vs {:?}", cf, cr);
            } else {
                for (a, b) in cf.iter().zip(cr) {
                    for (x, y) in [(a.influence_sq, b.influence_sq), (a.terms.dphi_ali, b.terms.dphi_ali),
                                   (a.terms.dphi_att, b.terms.dphi_att), (a.terms.dv, b.terms.dv),
                                   (a.terms.dvz, b.terms.dvz)] {
                        prop_assert!(close(x, y), "{:?} vs {:?}", a, b);
                    }
                }
                for (x, y) in [(fast.omega, slow.omega), (fast.v_cmd, slow.v_cmd), (fast.vz_cmd, slow.vz_cmd),
                               (fast.dphi, slow.dphi), (fast.dv, slow.dv), (fast.dvz, slow.dvz)] {
                    prop_assert!(close(x, y), "{:?} vs {:?}", fast, slow);
                }
            }
        }

        #[test]
        fn test_order_of_neighbours_is_irrelevant(
            own in kinematics(0),
            peers in prop::collection::vec(kinematics(1), 1..10),
            rotate in 0usize..10,
            k in 1usize..4,
        ) {
            let p = Params { k, ..Params::default() };
            let peers: Vec<Kinematics> = peers.into_iter().enumerate()
                .map(|(n, mut j)| { j.id = n as u32 + 1; j }).collect();
            let mut shuffled = peers.clone();
            shuffled.rotate_left(rotate % peers.len());
            shuffled.reverse();
            let (mut t1, mut t2) = (TopK::new(k), TopK::new(k));
            let d1 = decide(&own, &peers, &[], [0.0; 3], &p, &mut t1);
            let d2 = decide(&own, &shuffled, &[], [0.0; 3], &p, &mut t2);
            prop_assert_eq!(d1.omega.to_bits(), d2.omega.to_bits());
            prop_assert_eq!(d1.v_cmd.to_bits(), d2.v_cmd.to_bits());
            prop_assert_eq!(d1.vz_cmd.to_bits(), d2.vz_cmd.to_bits());
            prop_assert_eq!(t1.chosen(), t2.chosen());
        }
    }
}
