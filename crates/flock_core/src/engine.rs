//! The batch engine: a whole scenario in one call, and many independent runs in parallel.
//!
//! Each control tick follows the order of a lockstep distributed run (docs/architecture.md, "Clocks"):
//! schedule, telemetry, broadcasts through the link model, decisions, physics. With a finite
//! `R_comm`, broadcasts are offered only to receivers in the neighbouring cells of a grid of side
//! `R_comm`, so the cost per agent-step does not grow with N (messages beyond range would be
//! dropped by the link model anyway, without drawing anything).
//!
//! A sweep runs four runs of one size and length side by side, one run to a SIMD lane
//! ([`simulate_side_by_side`], `run_lanes.rs`): each gets the bits it gets alone
//! (docs/engine.md, "Runs side by side").

use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::agent::AgentBrain;
use crate::decision::{
    decide_all_side_by_side, decide_all_with, decision_noises_into, noise_stream, Decision,
    PairPath,
};
use crate::geometry::Kinematics;
use crate::link::StateMsg;
use crate::metrics::{self, TickMetrics};
use crate::neighbors::TopK;
use crate::params::ParamError;
use crate::rng::Stream;
use crate::run_lanes::{self, RUNS};
use crate::scenario::Scenario;
pub use crate::summary::{Summary, SummaryAccumulator};
use crate::world::{Telemetry, World};

/// What to keep of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct RunOptions {
    /// Keep positions, velocities, course references and chosen neighbours of recorded rows.
    pub states: bool,
    /// Keep the metric time series of recorded rows.
    pub metrics: bool,
    /// Run every message through the link model even when it is perfect (see
    /// [`crate::link::is_perfect`]); only tests that check the shortcut need this.
    pub full_links: bool,
    /// Keep, for recorded rows, what the processes of a distributed run would publish: the
    /// telemetry the agents read, the intruder tracks, the commands, the broadcasts' sequence
    /// numbers, the influences and every link's counters (see [`Recording`]). Implies
    /// `full_links`: an agent process runs every message through its link model, and counts it.
    pub messages: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            states: true,
            metrics: true,
            full_links: false,
            messages: false,
        }
    }
}

/// The recorded time series of a run; row r is control tick `r * record_every`, the state
/// before that tick's decision. Arrays are flat, row-major.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Recording {
    pub agents: usize,
    pub k: usize,
    pub t: Vec<f64>,
    /// (rows, N, 3)
    pub pos: Vec<f64>,
    /// (rows, N, 3), over ground.
    pub vel: Vec<f64>,
    /// (rows, N)
    pub phi_r: Vec<f64>,
    /// (rows, N, k), -1 where fewer than k were known; -1 on the last row (no decision).
    pub neighbours: Vec<i64>,
    pub p: Vec<f64>,
    pub d: Vec<f64>,
    pub dmin: Vec<f64>,
    pub milling: Vec<f64>,
    /// (rows, 3), NaN when no intruder is in flight.
    pub intruder_pos: Vec<f64>,
    /// Approach index of the intruder in flight, -1 when none.
    pub intruder_approach: Vec<i64>,
    pub g_ali: Vec<f64>,
    pub g_att: Vec<f64>,
    /// Intruder tracks K per row of `intruder_tracks` (the scenario's plan: 0 or 1). This field
    /// and those below are the messages of recorded rows, kept with [`RunOptions::messages`]
    /// only; the last row, which no agent answers, has no command, broadcast or diagnostics.
    pub intruders: usize,
    /// (rows, N, 7) each vehicle's telemetry `[x, y, z, vx, vy, vz, phi_r]`, GPS position
    /// included: what the sim publishes and the agent decides on.
    pub telemetry: Vec<f64>,
    /// (rows, K, 7) intruder tracks `[x, y, z, vx, vy, vz, active]`, as the sim publishes them.
    pub intruder_tracks: Vec<f64>,
    /// (rows, N, 3) commands `[omega, v_cmd, vz_cmd]`; NaN on the last row.
    pub commands: Vec<f64>,
    /// (rows,) sequence number of the row's state broadcasts (every agent's is the same), -1 on
    /// ticks without a broadcast and on the last row.
    pub broadcast_seq: Vec<i64>,
    /// (rows, N, k) influence `I_ij` of each chosen neighbour, NaN where fewer than k were chosen.
    pub influences: Vec<f64>,
    /// (rows, N, N, 3) counters `[delivered, dropped, late]` of the link from j into i after i's
    /// decision, -1 where i keeps no link from j (never heard, or forgotten and retired): the
    /// `links` of agent i's `Diag`.
    pub links: Vec<i64>,
}

impl Recording {
    /// An empty recording of `rows` rows with room for every series `opts` keeps, so that no
    /// series is moved while the run grows it.
    fn with_room(rows: usize, n: usize, k: usize, intruders: usize, opts: RunOptions) -> Self {
        let room = |per_row: usize, kept: bool| if kept { rows * per_row } else { 0 };
        let (m, s, l) = (opts.metrics, opts.states, opts.messages);
        Recording {
            agents: n,
            k,
            intruders,
            t: Vec::with_capacity(rows),
            pos: Vec::with_capacity(room(n * 3, s)),
            vel: Vec::with_capacity(room(n * 3, s)),
            phi_r: Vec::with_capacity(room(n, s)),
            neighbours: Vec::with_capacity(room(n * k, s)),
            p: Vec::with_capacity(room(1, m)),
            d: Vec::with_capacity(room(1, m)),
            dmin: Vec::with_capacity(room(1, m)),
            milling: Vec::with_capacity(room(1, m)),
            intruder_pos: Vec::with_capacity(room(3, m)),
            intruder_approach: Vec::with_capacity(room(1, m)),
            g_ali: Vec::with_capacity(room(1, m)),
            g_att: Vec::with_capacity(room(1, m)),
            telemetry: Vec::with_capacity(room(n * 7, l)),
            intruder_tracks: Vec::with_capacity(room(intruders * 7, l)),
            commands: Vec::with_capacity(room(n * 3, l)),
            broadcast_seq: Vec::with_capacity(room(1, l)),
            influences: Vec::with_capacity(room(n * k, l)),
            links: Vec::with_capacity(room(n * n * 3, l)),
        }
    }
}

/// A finished run.
#[derive(Clone, Debug, PartialEq)]
pub struct Run {
    pub summary: Summary,
    pub recording: Recording,
}

/// Offers broadcasts to receivers: all-to-all, or through a grid when the range is finite.
struct Broadcaster {
    cells: Vec<((i64, i64), usize)>,
    /// Offer every broadcast to every receiver even with a finite range. The grid skips receivers
    /// out of range, which the link model would drop without a draw, so trajectories are the
    /// same; but an agent process hears every broadcast and counts each of those drops on a link
    /// it keeps, and the diagnostics' counters must count them too.
    everyone: bool,
}

impl Broadcaster {
    fn offer_all(
        &mut self,
        brains: &mut [AgentBrain],
        msgs: &[StateMsg],
        tel: &[Telemetry],
        now: f64,
        world: &World,
    ) {
        let p = &world.params;
        match p.r_comm.filter(|_| !self.everyone) {
            None => {
                for (brain, own) in brains.iter_mut().zip(tel) {
                    for m in msgs {
                        brain.receive(m, &own.pos, now, p);
                    }
                }
            }
            Some(r) => {
                let key = |u: &Vector3<f64>| ((u.x / r).floor() as i64, (u.y / r).floor() as i64);
                self.cells.clear();
                self.cells
                    .extend(msgs.iter().enumerate().map(|(n, m)| (key(&m.pos), n)));
                self.cells.sort_unstable();
                for (brain, own) in brains.iter_mut().zip(tel) {
                    let (cx, cy) = key(&own.pos);
                    for dx in -1..=1 {
                        let lo = self.cells.partition_point(|e| e.0 < (cx + dx, cy - 1));
                        let hi = self.cells.partition_point(|e| e.0 <= (cx + dx, cy + 1));
                        for &(_, n) in &self.cells[lo..hi] {
                            brain.receive(&msgs[n], &own.pos, now, p);
                        }
                    }
                }
            }
        }
    }
}

/// What the agents of a distributed run publish after deciding a tick: commands, the tick's
/// broadcast sequence number, influences and link counters (see [`Recording`]).
fn log_answers(rec: &mut Recording, brains: &[AgentBrain], cmds: &[Decision], msgs: &[StateMsg]) {
    let (n, k) = (brains.len(), rec.k);
    for c in cmds {
        rec.commands
            .extend_from_slice(&[c.omega, c.v_cmd, c.vz_cmd]);
    }
    rec.broadcast_seq
        .push(msgs.first().map_or(-1, |m| m.seq as i64));
    for brain in brains {
        let chosen = brain.chosen();
        rec.influences
            .extend((0..k).map(|c| chosen.get(c).map_or(f64::NAN, |x| x.influence())));
        let start = rec.links.len();
        rec.links.extend(std::iter::repeat_n(-1, n * 3));
        for (peer, c) in brain.link_counters() {
            let at = start + peer as usize * 3;
            rec.links[at..at + 3].copy_from_slice(&[
                c.delivered as i64,
                c.dropped as i64,
                c.late as i64,
            ]);
        }
    }
}

/// Run one scenario with one seed.
pub fn simulate(scenario: &Scenario, seed: u64, opts: RunOptions) -> Result<Run, ParamError> {
    simulate_with(scenario, seed, opts, PairPath::Fast)
}

/// [`simulate`] with the given pair path: [`PairPath::Reference`] runs the straightforward one,
/// for the benchmarks that time both side by side and the tests that compare them.
pub fn simulate_with(
    scenario: &Scenario,
    seed: u64,
    opts: RunOptions,
    path: PairPath,
) -> Result<Run, ParamError> {
    let mut run = RunState::new(scenario, seed, opts, path)?;
    while run.observe() {
        run.decide();
        run.act();
    }
    Ok(run.into_run())
}

/// [`RUNS`] runs at once: each gives, bit for bit, what [`simulate`] gives it alone. Runs of
/// swarms of one size and one number of ticks go in lockstep. At every tick where all of them
/// decide over perfect links with parameters that [`run_lanes::fits`] takes, their decisions go
/// through the lanes together (`decision::decide_all_side_by_side`); their physics does too where
/// [`World::step_side_by_side`] takes them. Otherwise, and for runs that differ in size or
/// length, each run goes alone.
pub fn simulate_side_by_side(
    jobs: [(&Scenario, u64); RUNS],
    opts: RunOptions,
) -> [Result<Run, ParamError>; RUNS] {
    let alone = || jobs.map(|(sc, seed)| simulate(sc, seed, opts));
    let Ok(runs) = jobs
        .iter()
        .map(|&(sc, seed)| RunState::new(sc, seed, opts, PairPath::Fast))
        .collect::<Result<Vec<_>, _>>()
    else {
        return alone();
    };
    let Ok(mut runs): Result<[RunState; RUNS], _> = runs.try_into() else {
        unreachable!("RUNS states from RUNS jobs")
    };
    if runs
        .iter()
        .any(|r| r.n != runs[0].n || r.ticks != runs[0].ticks)
    {
        return alone();
    }
    let n = runs[0].n;
    // The four worlds' vehicles lane by lane, for the metrics.
    let (mut pos, mut vel) = (Vec::with_capacity(n), Vec::with_capacity(n));
    // The runs' counts of schedule changes, and whether their parameters fit side by side then
    // and whether they share the parameters of the own terms.
    let mut fitting: Option<([u64; RUNS], bool, bool)> = None;
    loop {
        let metrics = (n <= metrics::SIDE_BY_SIDE_MAX && runs.iter().all(RunState::wants_metrics))
            .then(|| {
                pos.clear();
                vel.clear();
                for i in 0..n {
                    let v = runs.each_ref().map(|r| &r.world.vehicles[i]);
                    let g = v.map(|v| v.ground_velocity());
                    pos.push(std::array::from_fn(|a| {
                        std::array::from_fn(|r| v[r].pos[a])
                    }));
                    vel.push(std::array::from_fn(|a| std::array::from_fn(|r| g[r][a])));
                }
                metrics::side_by_side::<RUNS>(&pos, &vel)
            });
        let mut given = metrics.map_or([None; RUNS], |m| m.map(Some)).into_iter();
        let going = runs
            .each_mut()
            .map(|r| r.observe_given(given.next().expect("one for each run")));
        if !going[0] {
            assert!(going.iter().all(|g| !g), "the runs have the same length");
            break;
        }
        let [a, b, c, d] = &mut runs;
        // Whether the parameters fit is asked again only once a schedule has changed them.
        let changes = [a.changes, b.changes, c.changes, d.changes];
        if fitting.is_none_or(|(held, _, _)| held != changes) {
            let p = [
                &a.world.params,
                &b.world.params,
                &c.world.params,
                &d.world.params,
            ];
            fitting = Some((changes, run_lanes::fits(a.n, p), run_lanes::own_alike(p)));
        }
        let (fit, own_alike) = fitting.map_or((false, false), |(_, fit, own)| (fit, own));
        let together = [&*a, &*b, &*c, &*d].iter().all(|r| r.perfect) && fit;
        if together {
            decide_all_side_by_side(
                [&a.known, &b.known, &c.known, &d.known],
                [&a.intruders, &b.intruders, &c.intruders, &d.intruders],
                [&a.noises, &b.noises, &c.noises, &d.noises],
                [
                    &a.world.params,
                    &b.world.params,
                    &c.world.params,
                    &d.world.params,
                ],
                own_alike,
                [&mut a.tops, &mut b.tops, &mut c.tops, &mut d.tops],
                // Only the recorded neighbours read the chosen after the decisions.
                opts.states,
                [&mut a.cmds, &mut b.cmds, &mut c.cmds, &mut d.cmds],
            );
        } else {
            runs.iter_mut().for_each(RunState::decide);
        }
        runs.iter_mut().for_each(RunState::record_decisions);
        let [a, b, c, d] = &mut runs;
        World::step_side_by_side(
            [&mut a.world, &mut b.world, &mut c.world, &mut d.world],
            [&a.cmds, &b.cmds, &c.cmds, &d.cmds],
        );
        for r in runs.iter_mut() {
            r.tick += 1;
        }
    }
    runs.map(|r| Ok(r.into_run()))
}

/// One run between ticks: the world, the agents' brains, the per-tick buffers (reused, so that
/// the step does not allocate) and what is kept. A tick is [`RunState::observe`] (schedule,
/// telemetry, metrics, recording), [`RunState::decide`] and [`RunState::act`] (the physics).
struct RunState<'a> {
    scenario: &'a Scenario,
    seed: u64,
    opts: RunOptions,
    path: PairPath,
    world: World,
    n: usize,
    k: usize,
    ticks: u64,
    tick: u64,
    /// Whether every tick's decision is over perfect links ([`decide_all_with`]): the links are
    /// perfect at every tick of the run ([`World::links_perfect_throughout`]) and neither the
    /// full link model nor the messages are asked for.
    perfect: bool,
    /// How many ticks so far the schedule changed a parameter at: the parameters are the same
    /// as long as this count is.
    changes: u64,
    /// Whether this tick is recorded.
    recorded: bool,
    brains: Vec<AgentBrain>,
    rec: Recording,
    broadcaster: Broadcaster,
    tel: Vec<Telemetry>,
    msgs: Vec<StateMsg>,
    known: Vec<Kinematics>,
    noises: Vec<[f64; 3]>,
    /// Each agent's stream of decision noises, agent i at index i.
    noise_streams: Vec<Stream>,
    pos: Vec<Vector3<f64>>,
    intruders: Vec<Vector3<f64>>,
    vel: Vec<Vector3<f64>>,
    tops: Vec<TopK>,
    cmds: Vec<Decision>,
    summary: SummaryAccumulator,
}

impl<'a> RunState<'a> {
    fn new(
        scenario: &'a Scenario,
        seed: u64,
        opts: RunOptions,
        path: PairPath,
    ) -> Result<Self, ParamError> {
        let world = World::new(scenario, seed)?;
        let n = world.n();
        let k = scenario.params.k;
        let ticks = scenario.ticks();
        let mut summary = SummaryAccumulator::new(n, world.params.t_skip, world.params.d_col);
        summary.reserve(ticks as usize + 1);
        // Rows are the ticks 0, record_every, ... up to the last.
        let rows = (ticks / scenario.record_every as u64 + 1) as usize;
        let rec = Recording::with_room(rows, n, k, world.intruder_tracks().len(), opts);
        Ok(RunState {
            scenario,
            seed,
            opts,
            path,
            n,
            k,
            ticks,
            tick: 0,
            perfect: !opts.full_links && !opts.messages && world.links_perfect_throughout(),
            changes: 0,
            recorded: false,
            brains: (0..n as u32).map(|i| AgentBrain::new(i, seed)).collect(),
            rec,
            broadcaster: Broadcaster {
                cells: Vec::new(),
                everyone: opts.messages,
            },
            tel: Vec::with_capacity(n),
            msgs: Vec::with_capacity(n),
            known: Vec::with_capacity(n),
            noises: Vec::with_capacity(n),
            noise_streams: (0..n as u32).map(|i| noise_stream(seed, i)).collect(),
            pos: Vec::with_capacity(n),
            intruders: Vec::with_capacity(1),
            vel: Vec::with_capacity(n),
            tops: vec![TopK::new(k); n],
            cmds: vec![Decision::default(); n],
            summary,
            world,
        })
    }

    /// The start of the tick: schedule, telemetry, metrics and recording; then, unless this was
    /// the last tick (`false`), what the decision needs.
    fn observe(&mut self) -> bool {
        self.observe_given(None)
    }

    /// Whether this tick's metrics are needed: the tick enters the summary or is recorded with
    /// its metrics.
    fn wants_metrics(&self) -> bool {
        self.summary.counts(self.world.time())
            || (self.opts.metrics && self.tick.is_multiple_of(self.scenario.record_every as u64))
    }

    /// [`RunState::observe`], with this tick's metrics given when they were computed with other
    /// runs' (`metrics::side_by_side`); computed here otherwise, if [wanted](Self::wants_metrics).
    fn observe_given(&mut self, given: Option<TickMetrics>) -> bool {
        let (n, k, opts) = (self.n, self.k, self.opts);
        // Before the schedule, as when the metrics were computed for this tick with others'.
        let wanted = self.wants_metrics();
        let world = &mut self.world;
        let rec = &mut self.rec;
        let log = opts.messages;
        if !world.apply_schedule().is_empty() {
            self.changes += 1;
        }
        let now = world.time();
        // Over perfect links the agents' telemetry is only what they know of each other
        // (`known`, below): it is not built.
        self.tel.clear();
        if !self.perfect {
            self.tel.extend((0..n).map(|i| world.telemetry(i)));
        }

        let recorded = self.tick.is_multiple_of(self.scenario.record_every as u64);
        self.recorded = recorded;
        // The metrics of a tick that neither enters the summary nor is recorded are not needed.
        let m = match given {
            Some(m) if wanted => m,
            _ if wanted => {
                let (pos, vel) = (&mut self.pos, &mut self.vel);
                pos.clear();
                pos.extend(world.vehicles.iter().map(|v| v.pos));
                vel.clear();
                vel.extend(world.vehicles.iter().map(|v| v.ground_velocity()));
                TickMetrics::of(pos, vel)
            }
            _ => TickMetrics {
                polarization: f64::NAN,
                dispersion: f64::NAN,
                min_distance: f64::NAN,
                milling: f64::NAN,
            },
        };
        let (pol, disp, dmin, mill) = (m.polarization, m.dispersion, m.min_distance, m.milling);
        self.summary.add(now, pol, disp, dmin, mill);
        if recorded {
            rec.t.push(now);
            if opts.metrics {
                rec.p.push(pol);
                rec.d.push(disp);
                rec.dmin.push(dmin);
                rec.milling.push(mill);
                rec.g_ali.push(world.params.g_ali);
                rec.g_att.push(world.params.g_att);
                match world.intruder.as_ref().filter(|x| x.active()) {
                    Some(x) => {
                        rec.intruder_pos.extend_from_slice(x.pos.as_slice());
                        rec.intruder_approach.push(x.approach);
                    }
                    None => {
                        rec.intruder_pos.extend_from_slice(&[f64::NAN; 3]);
                        rec.intruder_approach.push(-1);
                    }
                }
            }
            if opts.states {
                for v in &world.vehicles {
                    rec.pos.extend_from_slice(v.pos.as_slice());
                    rec.vel.extend_from_slice(v.ground_velocity().as_slice());
                    rec.phi_r.push(v.phi_r);
                }
            }
            if log {
                rec.telemetry.extend(self.tel.iter().flat_map(|t| t.row()));
                rec.intruder_tracks
                    .extend(world.intruder_tracks().iter().flat_map(|x| x.row));
            }
        }
        if self.tick == self.ticks {
            if recorded && opts.states {
                rec.neighbours.extend(std::iter::repeat_n(-1, n * k));
            }
            if recorded && log {
                rec.commands.extend(std::iter::repeat_n(f64::NAN, n * 3));
                rec.broadcast_seq.push(-1);
                rec.influences.extend(std::iter::repeat_n(f64::NAN, n * k));
                rec.links.extend(std::iter::repeat_n(-1, n * n * 3));
            }
            return false;
        }

        world.intruder_positions_into(&mut self.intruders);
        if self.perfect {
            self.known.clear();
            self.known.extend((0..n).map(|i| world.kinematics(i)));
            decision_noises_into(
                &self.noise_streams,
                world.tick,
                &world.params,
                &mut self.noises,
            );
        }
        true
    }

    /// This tick's decisions, over perfect links or through the agents' brains.
    fn decide(&mut self) {
        let world = &self.world;
        if self.perfect {
            decide_all_with(
                self.path,
                &self.known,
                &self.intruders,
                &self.noises,
                &world.params,
                &mut self.tops,
                &mut self.cmds,
            );
        } else {
            self.msgs.clear();
            self.msgs.extend(
                self.brains
                    .iter()
                    .zip(&self.tel)
                    .filter_map(|(b, t)| b.broadcast(t, &world.params)),
            );
            if !self.msgs.is_empty() {
                let now = world.time();
                self.broadcaster
                    .offer_all(&mut self.brains, &self.msgs, &self.tel, now, world);
            }
            for ((brain, t), cmd) in self
                .brains
                .iter_mut()
                .zip(&self.tel)
                .zip(self.cmds.iter_mut())
            {
                *cmd = brain.decide_with(self.path, t, &self.intruders, &world.params);
            }
        }
    }

    /// The end of the tick: what is recorded of the decisions, then the physics.
    fn act(&mut self) {
        self.record_decisions();
        self.world.step(&self.cmds);
        self.tick += 1;
    }

    /// What is recorded of this tick's decisions.
    fn record_decisions(&mut self) {
        let (k, rec) = (self.k, &mut self.rec);
        if self.recorded && self.opts.states {
            for (brain, top) in self.brains.iter().zip(&self.tops) {
                let chosen = if self.perfect {
                    top.chosen()
                } else {
                    brain.chosen()
                };
                rec.neighbours
                    .extend((0..k).map(|c| chosen.get(c).map_or(-1, |x| x.id as i64)));
            }
        }
        if self.recorded && self.opts.messages {
            log_answers(rec, &self.brains, &self.cmds, &self.msgs);
        }
    }

    fn into_run(self) -> Run {
        let p = &self.world.params;
        Run {
            summary: self
                .summary
                .finish(self.scenario.duration, self.seed, p.g_ali, p.g_att),
            recording: self.rec,
        }
    }
}

/// Run many (scenario, seed) jobs in parallel on `threads` threads (all cores when `None`).
/// Every job is independent and deterministic, so the results never depend on the thread count.
/// Jobs of swarms of one size and length go [`RUNS`] at a time through
/// [`simulate_side_by_side`], which gives each the bits [`simulate`] gives it alone.
pub fn simulate_many(
    jobs: &[(Scenario, u64)],
    threads: Option<usize>,
    opts: RunOptions,
    progress: &(dyn Fn(usize) + Sync),
) -> Result<Vec<Result<Run, ParamError>>, ParamError> {
    simulate_many_with(jobs, threads, opts, true, progress, &AtomicBool::new(false))
}

/// [`simulate_many`], with the runs side by side or (`side_by_side = false`, for the benchmarks
/// that time both) every run alone: the same results either way. Once `stop` is set, no further
/// run starts; the runs under way finish, and the sweep then gives an error instead of results.
pub fn simulate_many_with(
    jobs: &[(Scenario, u64)],
    threads: Option<usize>,
    opts: RunOptions,
    side_by_side: bool,
    progress: &(dyn Fn(usize) + Sync),
    stop: &AtomicBool,
) -> Result<Vec<Result<Run, ParamError>>, ParamError> {
    let mut builder = rayon::ThreadPoolBuilder::new();
    if let Some(t) = threads {
        builder = builder.num_threads(t.max(1));
    }
    let pool = builder
        .build()
        .map_err(|e| ParamError(format!("thread pool: {e}")))?;
    let groups = if side_by_side {
        side_by_side_groups(jobs)
    } else {
        (0..jobs.len()).map(|i| vec![i]).collect()
    };
    let done: Vec<Vec<(usize, Result<Run, ParamError>)>> = pool.install(|| {
        groups
            .par_iter()
            .map(|g| {
                if stop.load(Ordering::Relaxed) {
                    return Vec::new();
                }
                let out: Vec<(usize, Result<Run, ParamError>)> =
                    match <[usize; RUNS]>::try_from(&g[..]) {
                        Ok(four) => {
                            let runs =
                                simulate_side_by_side(four.map(|i| (&jobs[i].0, jobs[i].1)), opts);
                            g.iter().copied().zip(runs).collect()
                        }
                        Err(_) => g
                            .iter()
                            .map(|&i| (i, simulate(&jobs[i].0, jobs[i].1, opts)))
                            .collect(),
                    };
                progress(g.len());
                out
            })
            .collect()
    });
    if stop.load(Ordering::Relaxed) {
        return Err(ParamError(
            "the sweep was stopped before all its runs had run".into(),
        ));
    }
    let mut results: Vec<Option<Result<Run, ParamError>>> = (0..jobs.len()).map(|_| None).collect();
    for (i, r) in done.into_iter().flatten() {
        results[i] = Some(r);
    }
    Ok(results
        .into_iter()
        .map(|r| r.expect("every job ran once"))
        .collect())
}

/// The jobs in groups of [`RUNS`] that can run side by side (the same number of agents and of
/// ticks, in the order they come), and the rest one by one.
fn side_by_side_groups(jobs: &[(Scenario, u64)]) -> Vec<Vec<usize>> {
    let mut open: Vec<((usize, u64), Vec<usize>)> = Vec::new();
    let mut groups = Vec::new();
    for (i, (sc, _)) in jobs.iter().enumerate() {
        let key = (sc.agents, sc.ticks());
        match open.iter_mut().position(|(k, _)| *k == key) {
            Some(at) => {
                open[at].1.push(i);
                if open[at].1.len() == RUNS {
                    groups.push(open.swap_remove(at).1);
                }
            }
            None => open.push((key, vec![i])),
        }
    }
    for (_, rest) in open {
        groups.extend(rest.into_iter().map(|i| vec![i]));
    }
    groups
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{LossModel, Params};
    use crate::scenario::{Event, IntruderPlan};

    fn short(agents: usize, duration: f64, p: Params) -> Scenario {
        Scenario::steady(agents, duration, p)
    }

    #[test]
    fn the_summary_is_the_same_whether_or_not_the_metrics_are_recorded() {
        // Without the metric series the engine skips the metrics of ticks before T_skip; with
        // them (every tick recorded) it computes all. The summary must not tell the two apart.
        let p = Params {
            t_skip: 7.3,
            ..Params::default()
        };
        let mut sc = short(6, 20.0, p);
        sc.record_every = 1;
        let quiet = RunOptions {
            metrics: false,
            ..RunOptions::default()
        };
        let a = simulate(&sc, 3, quiet).unwrap();
        let b = simulate(&sc, 3, RunOptions::default()).unwrap();
        assert!(a.recording.p.is_empty() && b.recording.p.len() == sc.ticks() as usize + 1);
        assert!(a.summary.samples > 0 && a.summary.samples < b.recording.p.len());
        assert_eq!(format!("{:?}", a.summary), format!("{:?}", b.summary));
    }

    #[test]
    fn a_stopped_sweep_starts_no_further_run_and_gives_an_error() {
        let jobs: Vec<(Scenario, u64)> = (0..12)
            .map(|s| (short(5, 5.0, Params::default()), s))
            .collect();
        // One thread takes the groups in order: the stop set after the first group's progress
        // leaves the other two groups of four unstarted.
        let stop = AtomicBool::new(false);
        let groups = std::sync::Mutex::new(Vec::new());
        let out = simulate_many_with(
            &jobs,
            Some(1),
            RunOptions::default(),
            true,
            &|n| {
                groups.lock().unwrap().push(n);
                stop.store(true, Ordering::Relaxed);
            },
            &stop,
        );
        let err = out.expect_err("a stopped sweep gives no results");
        assert!(err.0.contains("stopped"), "{}", err.0);
        assert_eq!(*groups.lock().unwrap(), vec![RUNS]);
        // Not stopped, the same jobs all run.
        let all = simulate_many_with(
            &jobs,
            Some(1),
            RunOptions::default(),
            true,
            &|_| {},
            &AtomicBool::new(false),
        )
        .unwrap();
        assert!(all.iter().all(Result::is_ok) && all.len() == jobs.len());
    }

    #[test]
    fn test_same_seed_same_scenario_identical_trajectories_whatever_the_thread_count() {
        let p = Params {
            loss_model: LossModel::Bernoulli,
            p_loss: 0.1,
            jitter: 0.3,
            sigma_gps: 0.1,
            sigma_wind: 0.2,
            t_skip: 5.0,
            ..Params::default()
        };
        // Debug prints floats in their shortest round-trip form: equal text is equal bits (NaN included).
        let same = |a: &Run, b: &Run| assert_eq!(format!("{a:?}"), format!("{b:?}"));
        let jobs: Vec<(Scenario, u64)> = (0..6).map(|s| (short(8, 20.0, p.clone()), s)).collect();
        let one = simulate_many(&jobs, Some(1), RunOptions::default(), &|_| {}).unwrap();
        let all = simulate_many(&jobs, Some(4), RunOptions::default(), &|_| {}).unwrap();
        for (a, b) in one.iter().zip(&all) {
            same(a.as_ref().unwrap(), b.as_ref().unwrap());
        }
        let again = simulate(&jobs[2].0, 2, RunOptions::default()).unwrap();
        same(&again, one[2].as_ref().unwrap());
        let other = simulate(&jobs[2].0, 3, RunOptions::default()).unwrap();
        assert_ne!(
            other.recording.pos, again.recording.pos,
            "another seed, another run"
        );
    }

    #[test]
    fn recording_has_the_documented_shapes() {
        let sc = Scenario {
            record_every: 2,
            ..short(5, 10.0, Params::default())
        };
        let r = simulate(&sc, 1, RunOptions::default()).unwrap().recording;
        let rows = 11; // ticks 0, 2, ..., 20
        assert_eq!(r.t.len(), rows);
        assert_eq!(r.pos.len(), rows * 5 * 3);
        assert_eq!(r.neighbours.len(), rows * 5 * 2);
        assert_eq!(r.p.len(), rows);
        assert!(r.neighbours[..(rows - 1) * 10]
            .iter()
            .all(|&x| (0..5).contains(&x)));
    }

    #[test]
    fn every_series_gets_its_room_before_the_run() {
        // Every series kept, an intruder, and a last tick that is not a recorded one (22 ticks,
        // rows at 0, 3, ..., 21): each series had exactly the room it filled, so none was moved.
        let mut sc = Scenario {
            record_every: 3,
            ..short(5, 11.0, Params::default())
        };
        sc.intruder = Some(IntruderPlan {
            start: 2.0,
            attack_angles: vec![0.5],
            approaches: 1,
        });
        let opts = RunOptions {
            states: true,
            metrics: true,
            full_links: false,
            messages: true,
        };
        let r = simulate(&sc, 3, opts).unwrap().recording;
        assert_eq!((r.t.len(), r.intruders), (8, 1));
        let (ints, floats) = (
            [
                &r.neighbours,
                &r.intruder_approach,
                &r.broadcast_seq,
                &r.links,
            ],
            [
                &r.t,
                &r.pos,
                &r.vel,
                &r.phi_r,
                &r.p,
                &r.d,
                &r.dmin,
                &r.milling,
                &r.intruder_pos,
                &r.g_ali,
                &r.g_att,
                &r.telemetry,
                &r.intruder_tracks,
                &r.commands,
                &r.influences,
            ],
        );
        for (i, v) in ints.iter().enumerate() {
            assert_eq!(v.capacity(), v.len(), "integer series {i}");
        }
        for (i, v) in floats.iter().enumerate() {
            assert!(!v.is_empty(), "series {i}");
            assert_eq!(v.capacity(), v.len(), "series {i}");
        }
    }

    #[test]
    fn finite_range_grid_gives_the_same_trajectories_as_offering_to_everyone() {
        // A range that cuts the swarm: the messages run offers every broadcast to every agent.
        let p = Params {
            r_comm: Some(6.0),
            l0: 0.2,
            ..Params::default()
        };
        let sc = short(12, 60.0, p);
        let grid = simulate(&sc, 8, RunOptions::default()).unwrap();
        let everyone = simulate(&sc, 8, with_messages()).unwrap();
        assert_eq!(grid.recording.pos, everyone.recording.pos);
        assert_eq!(grid.recording.neighbours, everyone.recording.neighbours);
        // The range really cut links: some out-of-range broadcasts were counted dropped.
        let r = &everyone.recording;
        let dropped: i64 = r.links.chunks(3).filter(|c| c[1] > 0).map(|c| c[1]).sum();
        assert!(dropped > 0);
    }

    #[test]
    fn finite_range_grid_gives_the_same_trajectories_as_all_to_all() {
        // A range larger than the swarm: the grid path and the plain path must agree exactly.
        let mut p = Params {
            r_comm: Some(1e6),
            ..Params::default()
        };
        let a = simulate(&short(12, 30.0, p.clone()), 4, RunOptions::default()).unwrap();
        p.r_comm = None;
        let b = simulate(&short(12, 30.0, p), 4, RunOptions::default()).unwrap();
        assert_eq!(a.recording.pos, b.recording.pos);
    }

    #[test]
    fn perfect_link_shortcut_is_exact() {
        // The shortcut's run and the one with every message through the link model: the same.
        let same_as_full_links = |sc: &Scenario, what: &str| {
            let fast = simulate(sc, 5, RunOptions::default()).unwrap();
            let full = simulate(
                sc,
                5,
                RunOptions {
                    full_links: true,
                    ..RunOptions::default()
                },
            )
            .unwrap();
            assert_eq!(format!("{fast:?}"), format!("{full:?}"), "{what}");
        };
        let sc = Scenario {
            params: Params {
                t_skip: 0.0,
                ..Params::default()
            },
            ..short(9, 40.0, Params::default())
        };
        same_as_full_links(&sc, "perfect links");
        // With GPS noise (the shortcut reads each agent's position as its telemetry gives it),
        // and links that a schedule makes late halfway, or perfect halfway: the link model's
        // receivers hold what a run that went through them from the start holds.
        for (start, then) in [(0.0, 0.0), (0.0, 0.6), (0.6, 0.0)] {
            let mut late = sc.clone();
            late.params.sigma_gps = 0.5;
            late.params.l0 = start;
            late.schedule = vec![crate::scenario::Event {
                t: 20.0,
                param: "l0".into(),
                value: then,
            }];
            same_as_full_links(&late, &format!("l0 {start} then {then}"));
        }
    }

    /// Four jobs through [`simulate_side_by_side`] and through [`simulate`], one by one: the
    /// same bits, whatever the runs have in common.
    fn side_by_side_is_each_alone(jobs: [(Scenario, u64); RUNS], opts: RunOptions) {
        let together = simulate_side_by_side(jobs.each_ref().map(|(sc, s)| (sc, *s)), opts);
        for ((sc, seed), run) in jobs.iter().zip(&together) {
            let alone = simulate(sc, *seed, opts);
            assert_eq!(
                format!("{run:?}"),
                format!("{alone:?}"),
                "{} seed {seed}",
                sc.name
            );
        }
    }

    #[test]
    fn runs_side_by_side_give_each_runs_own_bits() {
        let named = |name: &str, sc: Scenario| Scenario {
            name: name.into(),
            ..sc
        };
        let gains = [(0.0, 0.2), (0.1, 0.5), (0.3, 0.35), (0.4, 0.8)];
        let quick = RunOptions {
            states: false,
            ..RunOptions::default()
        };
        // paper-sim with its arena, four pairs of gains, one of them with an intruder.
        let paper = |r: usize| {
            let (g_ali, g_att) = gains[r];
            let mut sc = short(
                10,
                60.0,
                Params {
                    g_ali,
                    g_att,
                    t_skip: 10.0,
                    ..Params::default()
                },
            );
            if r == 2 {
                sc.intruder = Some(IntruderPlan {
                    start: 20.0,
                    attack_angles: vec![1.0],
                    approaches: 2,
                });
            }
            (named("paper", sc), r as u64 + 7)
        };
        for opts in [RunOptions::default(), quick] {
            side_by_side_is_each_alone(std::array::from_fn(paper), opts);
        }
        // Intruders in three of the runs, starting at different times, one of them mid-tick:
        // while any flies, the four runs' vehicles still go through the tick in lanes and the
        // intruders step from the sums they leave.
        let intruders = |r: usize| {
            let mut sc = short(
                10,
                60.0,
                Params {
                    t_pause: 5.0,
                    ..Params::default()
                },
            );
            sc.intruder = (r != 1).then(|| IntruderPlan {
                start: 10.0 + 3.3 * r as f64,
                attack_angles: vec![r as f64, 2.0],
                approaches: 3,
            });
            (named("intruders", sc), 40 + r as u64)
        };
        side_by_side_is_each_alone(std::array::from_fn(intruders), RunOptions::default());
        // N = 40 (several blocks of pairs), no arena, 20 Hz, wind and GPS noise, k = 3.
        let wide = |r: usize| {
            let p = Params {
                arena: false,
                dt_c: 0.05,
                h: 0.05,
                t_share: 0.05,
                sigma_wind: 0.3,
                sigma_gps: 0.2,
                k: 3,
                g_ali: gains[r].0,
                ..Params::default()
            };
            (named("wide", short(40, 5.0, p)), 3)
        };
        side_by_side_is_each_alone(std::array::from_fn(wide), RunOptions::default());
        // Swarms whose ids need more than six bits of the candidates' keys, at the largest size
        // that goes side by side and at the next, which goes run by run.
        let large = |n: usize| {
            move |r: usize| {
                let p = Params {
                    arena: false,
                    r_init: 5.0 * (n as f64 / 10.0).sqrt(),
                    g_ali: gains[r].0,
                    g_att: gains[r].1,
                    t_skip: 0.0,
                    ..Params::default()
                };
                (named("large", short(n, 2.0, p)), 60 + r as u64)
            }
        };
        for n in [100, run_lanes::MAX_AGENTS, run_lanes::MAX_AGENTS + 1] {
            side_by_side_is_each_alone(std::array::from_fn(large(n)), RunOptions::default());
        }
        // No arena, as the phase diagrams, and summaries from different times (the metrics go
        // in lanes only at the ticks where every run needs them); then an arena of another size
        // in one run, whose own terms (wall, floor, altitude hold) then go run by run while the
        // pairs stay in lanes.
        let open = |r: usize| {
            let p = Params {
                arena: false,
                g_ali: gains[r].0,
                g_att: gains[r].1,
                t_skip: 10.0 * r as f64,
                ..Params::default()
            };
            (named("no arena", short(10, 60.0, p)), 20 + r as u64)
        };
        side_by_side_is_each_alone(std::array::from_fn(open), quick);
        let arenas = |r: usize| {
            let p = Params {
                r_a: if r == 2 { 30.0 } else { Params::default().r_a },
                ..Params::default()
            };
            (named("arenas", short(10, 60.0, p)), 30 + r as u64)
        };
        side_by_side_is_each_alone(std::array::from_fn(arenas), quick);
        // One lossy run: its ticks go alone, the others' too.
        let lossy = |r: usize| {
            let p = Params {
                p_loss: if r == 1 { 0.2 } else { 0.0 },
                ..Params::default()
            };
            (named("lossy", short(8, 30.0, p)), r as u64)
        };
        side_by_side_is_each_alone(std::array::from_fn(lossy), RunOptions::default());
        // Constants that differ beyond the gains, and a schedule that changes the gains.
        let unlike = |r: usize| {
            let p = Params {
                l_ali: if r == 3 { 4.0 } else { Params::default().l_ali },
                ..Params::default()
            };
            let mut sc = short(10, 40.0, p);
            sc.schedule = vec![Event {
                t: 10.0 + r as f64,
                param: "g_ali".into(),
                value: 0.05 * r as f64,
            }];
            (named("unlike", sc), 11)
        };
        side_by_side_is_each_alone(std::array::from_fn(unlike), RunOptions::default());
        // Four runs of which run `changed` alone has `param` set to `value` at t = 15 s.
        let one_changes = |name: &'static str, changed: usize, param: &'static str, value: f64| {
            move |r: usize| {
                let mut sc = short(10, 40.0, Params::default());
                if r == changed {
                    sc.schedule = vec![Event {
                        t: 15.0,
                        param: param.into(),
                        value,
                    }];
                }
                named(name, sc)
            }
        };
        // A schedule that changes a constant beyond the gains in one run: the runs go through
        // the lanes together before it and no longer after it.
        let drifting = one_changes("drifting", 1, "l_ali", 4.0);
        side_by_side_is_each_alone(
            std::array::from_fn(|r| (drifting(r), 30 + r as u64)),
            RunOptions::default(),
        );
        // One that changes the height held in one run: the pairs stay in lanes, the terms from
        // an agent's own state then go run by run.
        let held = one_changes("held", 2, "z_alt", 11.0);
        side_by_side_is_each_alone(
            std::array::from_fn(|r| (held(r), 50 + r as u64)),
            RunOptions::default(),
        );
        // Different sizes and lengths, and an invalid job.
        let mixed = |r: usize| {
            let sc = match r {
                0 => short(10, 30.0, Params::default()),
                1 => short(12, 30.0, Params::default()),
                2 => short(10, 31.0, Params::default()),
                _ => short(1, 30.0, Params::default()),
            };
            (named("mixed", sc), 5)
        };
        side_by_side_is_each_alone(std::array::from_fn(mixed), RunOptions::default());
    }

    #[test]
    fn a_sweep_gives_the_same_bits_whatever_its_grouping_and_threads() {
        // Nine jobs of two sizes: one group of four side by side and the rest alone; each the
        // same as when it comes alone.
        let jobs: Vec<(Scenario, u64)> = (0..9)
            .map(|i| {
                let p = Params {
                    g_ali: 0.05 * i as f64,
                    ..Params::default()
                };
                (short(if i % 3 == 0 { 6 } else { 10 }, 30.0, p), i)
            })
            .collect();
        assert_eq!(
            side_by_side_groups(&jobs),
            vec![
                vec![1, 2, 4, 5],
                vec![0],
                vec![3],
                vec![6],
                vec![7],
                vec![8]
            ]
        );
        let opts = RunOptions::default();
        let all = simulate_many(&jobs, Some(2), opts, &|_| {}).unwrap();
        let alone = simulate_many_with(
            &jobs,
            Some(1),
            opts,
            false,
            &|_| {},
            &AtomicBool::new(false),
        )
        .unwrap();
        for (i, job) in jobs.iter().enumerate() {
            let one = simulate_many(std::slice::from_ref(job), Some(1), opts, &|_| {}).unwrap();
            assert_eq!(format!("{:?}", all[i]), format!("{:?}", one[0]), "job {i}");
            assert_eq!(
                format!("{:?}", all[i]),
                format!("{:?}", alone[i]),
                "job {i}"
            );
        }
    }

    fn with_messages() -> RunOptions {
        RunOptions {
            messages: true,
            ..RunOptions::default()
        }
    }

    #[test]
    fn keeping_the_messages_changes_no_trajectory() {
        let p = Params {
            loss_model: LossModel::Bernoulli,
            p_loss: 0.2,
            l0: 0.3,
            sigma_gps: 0.1,
            ..Params::default()
        };
        for sc in [short(7, 30.0, Params::default()), short(7, 30.0, p)] {
            let plain = simulate(&sc, 3, RunOptions::default()).unwrap();
            let logged = simulate(&sc, 3, with_messages()).unwrap();
            assert_eq!(
                format!("{:?}", plain.summary),
                format!("{:?}", logged.summary)
            );
            let r = &logged.recording;
            let trajectory = |x: &Recording| format!("{:?}", (&x.pos, &x.vel, &x.neighbours, &x.p));
            assert_eq!(trajectory(&plain.recording), trajectory(r));
            assert!(plain.recording.telemetry.is_empty() && plain.recording.links.is_empty());
        }
    }

    #[test]
    fn messages_of_a_perfect_link_count_every_broadcast_delivered() {
        let (n, duration) = (5, 10.0);
        let sc = short(n, duration, Params::default());
        let r = simulate(&sc, 2, with_messages()).unwrap().recording;
        let rows = r.t.len();
        assert_eq!(rows, 21);
        assert_eq!(
            (r.telemetry.len(), r.commands.len(), r.influences.len()),
            (rows * n * 7, rows * n * 3, rows * n * 2)
        );
        assert_eq!((r.intruders, r.intruder_tracks.len()), (0, 0));
        // No GPS noise: the telemetry is the true state.
        for row in 0..rows {
            for i in 0..n {
                let tel = &r.telemetry[(row * n + i) * 7..][..7];
                assert_eq!(&tel[..3], &r.pos[(row * n + i) * 3..][..3]);
                assert_eq!(tel[6], r.phi_r[row * n + i]);
            }
        }
        for row in 0..rows - 1 {
            // T_share = dt_c: a broadcast every tick, numbered by its tick.
            assert_eq!(r.broadcast_seq[row], row as i64);
            for i in 0..n {
                for j in 0..n {
                    let c = &r.links[((row * n + i) * n + j) * 3..][..3];
                    let expected = if i == j {
                        [-1, -1, -1]
                    } else {
                        [row as i64 + 1, 0, 0]
                    };
                    assert_eq!(c, expected, "row {row}, link {j} -> {i}");
                }
                let inf = &r.influences[(row * n + i) * 2..][..2];
                assert!(inf[0] >= inf[1] && inf[1] > 0.0, "{inf:?}");
                assert!(r.commands[(row * n + i) * 3..][..3]
                    .iter()
                    .all(|x| x.is_finite()));
            }
        }
        // The last row is nobody's decision.
        assert_eq!(r.broadcast_seq[rows - 1], -1);
        assert!(r.commands[(rows - 1) * n * 3..].iter().all(|x| x.is_nan()));
        assert!(r.links[(rows - 1) * n * n * 3..].iter().all(|&x| x == -1));
    }

    #[test]
    fn messages_keep_lost_links_and_intruder_tracks() {
        let mut sc = short(
            6,
            20.0,
            Params {
                loss_model: LossModel::Bernoulli,
                p_loss: 0.5,
                t_share: 1.0,
                ..Params::default()
            },
        );
        sc.intruder = Some(crate::scenario::IntruderPlan {
            start: 5.0,
            attack_angles: vec![0.0],
            approaches: 0,
        });
        let r = simulate(&sc, 9, with_messages()).unwrap().recording;
        let (rows, n) = (r.t.len(), 6);
        assert_eq!((r.intruders, r.intruder_tracks.len()), (1, rows * 7));
        // The track is inactive (position zero) up to its start at tick 10, in flight from the
        // physics step that starts there on.
        let active: Vec<f64> = (0..rows)
            .map(|row| r.intruder_tracks[row * 7 + 6])
            .collect();
        assert_eq!(active[..11], [0.0; 11]);
        assert_eq!(active[11], 1.0);
        assert_eq!(r.intruder_tracks[..3], [0.0; 3]);
        assert!(r.intruder_tracks[11 * 7..][..3].iter().any(|&x| x != 0.0));
        // A broadcast every other tick, 20 by the last decision, half of them lost. A link whose
        // peer was forgotten is retired and starts counting afresh when heard again, so a link
        // counts at most the 20; none is late without latency.
        assert_eq!(&r.broadcast_seq[..5], &[0, -1, 1, -1, 2]);
        let last = rows - 2;
        let (mut delivered, mut dropped, mut whole) = (0, 0, 0);
        for i in 0..n {
            for j in (0..n).filter(|&j| j != i) {
                let c = &r.links[((last * n + i) * n + j) * 3..][..3];
                if c == [-1, -1, -1] {
                    continue; // forgotten, nothing in flight: retired
                }
                assert!(
                    c.iter().all(|&x| x >= 0) && c[0] + c[1] <= 20 && c[2] == 0,
                    "{c:?}"
                );
                whole += (c[0] + c[1] == 20) as usize;
                delivered += c[0];
                dropped += c[1];
            }
        }
        assert!(whole > 10, "most links never retired: {whole}");
        assert!(delivered > 150 && dropped > 150, "{delivered} / {dropped}");
    }

    #[test]
    fn schedule_changes_gains_at_the_right_tick() {
        let mut sc = short(4, 10.0, Params::default());
        sc.schedule.push(crate::scenario::Event {
            t: 5.0,
            param: "g_ali".into(),
            value: 0.05,
        });
        let r = simulate(&sc, 0, RunOptions::default()).unwrap().recording;
        assert_eq!(r.g_ali[9], 0.2);
        assert_eq!(r.g_ali[10], 0.05);
    }

    #[test]
    fn fast_and_straightforward_pair_paths_give_the_same_runs_within_tolerance() {
        // Both link paths (the perfect-link shortcut and every message through the link model),
        // noise on: the same neighbours at every tick and positions within 1e-9 over 30 s; the
        // paths differ only by the last bits of exp (docs/engine.md, "The fast pair path").
        for full_links in [false, true] {
            let sc = short(10, 30.0, Params::default());
            let opts = RunOptions {
                full_links,
                ..RunOptions::default()
            };
            let fast = simulate_with(&sc, 7, opts, PairPath::Fast)
                .unwrap()
                .recording;
            let slow = simulate_with(&sc, 7, opts, PairPath::Reference)
                .unwrap()
                .recording;
            assert_eq!(fast.neighbours, slow.neighbours);
            let worst = fast
                .pos
                .iter()
                .zip(&slow.pos)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f64::max);
            assert!(worst < 1e-9, "positions {worst:e} apart");
        }
    }

    #[test]
    fn the_swarm_stays_cohesive_without_collisions_in_paper_sim() {
        let sc = short(10, 200.0, Params::default());
        let s = simulate(&sc, 11, RunOptions::default()).unwrap().summary;
        assert!(s.mean_d < 15.0, "cohesive: D = {}", s.mean_d);
        assert!(s.min_dmin > 0.3, "no near-collisions: {}", s.min_dmin);
    }
}
