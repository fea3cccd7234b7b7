//! The simulator's truth (docs/architecture.md, "The sim owns the truth"): vehicle dynamics, wind,
//! GPS, intruders, the gain schedule and the clock. The batch engine and the `sim-node` process
//! both drive one `World`; agents only ever see its telemetry.

use nalgebra::Vector3;

use crate::decision::Decision;
use crate::dynamics::{
    gps_position, gust_step, initial_gust, integrate_step_at, substeps_side_by_side, MidCourse,
    StepConstants, SubstepSums, VehicleState,
};
use crate::geometry::Kinematics;
use crate::intruder::IntruderPath;
use crate::params::{ParamError, Params};
use crate::rng::{Draws, Purpose};
use crate::run_lanes::RUNS;
use crate::scenario::{Event, Scenario};

/// Initial agents are at least this far apart (docs/model.md section 6).
pub const MIN_INITIAL_SPACING: f64 = 1.5;
/// Rejection-sampling attempts per agent before the disc is widened by 10 %: a disc too small for
/// N agents 1.5 m apart would otherwise never fill (documented in the README's model notes).
const ATTEMPTS_BEFORE_WIDENING: u64 = 1000;

/// What an agent's autopilot reports of its own vehicle at a control tick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Telemetry {
    pub id: u32,
    pub tick: u64,
    pub t: f64,
    /// GPS position (true position plus GPS noise).
    pub pos: Vector3<f64>,
    /// Velocity over ground.
    pub vel: Vector3<f64>,
    pub phi_r: f64,
}

impl Telemetry {
    /// The wire row `[x, y, z, vx, vy, vz, phi_r]` the sim publishes.
    pub fn row(&self) -> [f64; 7] {
        [
            self.pos.x, self.pos.y, self.pos.z, self.vel.x, self.vel.y, self.vel.z, self.phi_r,
        ]
    }
}

/// The sim's track of one intruder at a tick: the row `[x, y, z, vx, vy, vz, active]` it publishes
/// (position zero while the intruder is not in flight) and the index of the approach in flight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IntruderTrack {
    pub row: [f64; 7],
    pub approach: i64,
}

/// Initial conditions: uniform in a disc of radius `r_init` at `z_alt +- 1`, at least 1.5 m apart,
/// courses uniform, speed `V0`.
pub fn initial_states(n: usize, seed: u64, p: &Params) -> Vec<VehicleState> {
    let mut out: Vec<VehicleState> = Vec::with_capacity(n);
    let mut radius = p.r_init;
    for i in 0..n as u32 {
        let mut attempt = 0u64;
        loop {
            let mut d = Draws::at(seed, Purpose::Init, i, 0, attempt);
            let r = radius * d.uniform().sqrt();
            let a = std::f64::consts::TAU * d.uniform();
            let z = p.z_alt + 2.0 * d.uniform() - 1.0;
            let course = std::f64::consts::TAU * d.uniform() - std::f64::consts::PI;
            let pos = Vector3::new(r * libm::cos(a), r * libm::sin(a), z);
            let spacing2 = MIN_INITIAL_SPACING * MIN_INITIAL_SPACING;
            if out.iter().all(|s| (s.pos - pos).norm_squared() >= spacing2) {
                out.push(VehicleState {
                    pos,
                    vel: Vector3::new(p.v0 * libm::cos(course), p.v0 * libm::sin(course), 0.0),
                    phi_r: course,
                    wind: initial_gust(seed, i, p),
                });
                break;
            }
            attempt += 1;
            if attempt.is_multiple_of(ATTEMPTS_BEFORE_WIDENING) {
                radius *= 1.1;
            }
        }
    }
    out
}

/// The simulated world of one run.
#[derive(Clone, Debug)]
pub struct World {
    pub params: Params,
    pub seed: u64,
    pub vehicles: Vec<VehicleState>,
    pub intruder: Option<IntruderPath>,
    /// Current control tick; sim time is `tick * dt_c`.
    pub tick: u64,
    schedule: Vec<Event>,
    next_event: usize,
    consts: StepConstants,
    physics_step: u64,
    /// Scratch: each vehicle's mid-step course during a tick.
    mid: Vec<MidCourse>,
    /// Scratch of [`World::step_side_by_side`] while an intruder flies (the first world's): the
    /// swarms' sums at each substep.
    sums: Vec<SubstepSums>,
}

impl World {
    pub fn new(scenario: &Scenario, seed: u64) -> Result<Self, ParamError> {
        scenario.check()?;
        let p = scenario.params.clone();
        let mut schedule = scenario.schedule.clone();
        schedule.sort_by(|a, b| a.t.total_cmp(&b.t));
        Ok(World {
            vehicles: initial_states(scenario.agents, seed, &p),
            intruder: scenario.intruder.as_ref().map(|plan| {
                IntruderPath::new(plan.start, plan.attack_angles.clone(), plan.approaches)
            }),
            consts: StepConstants::new(&p),
            params: p,
            seed,
            tick: 0,
            schedule,
            next_event: 0,
            physics_step: 0,
            mid: Vec::with_capacity(scenario.agents),
            sums: Vec::new(),
        })
    }

    pub fn n(&self) -> usize {
        self.vehicles.len()
    }

    /// Sim time of the current tick, `tick * dt_c` (a product, never a running sum, so every
    /// process computes the same bits).
    pub fn time(&self) -> f64 {
        self.tick as f64 * self.params.dt_c
    }

    /// Apply the schedule's events due at the current tick; returns what changed.
    pub fn apply_schedule(&mut self) -> Vec<(String, f64)> {
        let now = self.time();
        let mut changed = Vec::new();
        while self.next_event < self.schedule.len()
            && self.schedule[self.next_event].t <= now + 1e-9
        {
            let e = &self.schedule[self.next_event];
            // Checked when the scenario was accepted, so this cannot fail.
            self.params
                .set(&e.param, e.value)
                .expect("scheduled value was checked");
            changed.push((e.param.clone(), e.value));
            self.next_event += 1;
        }
        changed
    }

    /// Whether the links are perfect ([`crate::link::is_perfect`]) from now to the end: with the
    /// current parameters and after each of the schedule's events still to come, in the order
    /// they will be applied. The batch engine's perfect-link shortcut holds only then: the
    /// receivers of the link model are not fed while it is taken, so a run whose links stop
    /// being perfect (or start being) goes through the link model all the way.
    pub fn links_perfect_throughout(&self) -> bool {
        let mut p = self.params.clone();
        crate::link::is_perfect(&p)
            && self.schedule[self.next_event..]
                .iter()
                .all(|e| p.set(&e.param, e.value).is_ok() && crate::link::is_perfect(&p))
    }

    /// Telemetry of vehicle `i` at the current tick.
    pub fn telemetry(&self, i: usize) -> Telemetry {
        let s = &self.vehicles[i];
        Telemetry {
            id: i as u32,
            tick: self.tick,
            t: self.time(),
            pos: gps_position(&s.pos, self.seed, i as u32, self.tick, &self.params),
            vel: s.ground_velocity(),
            phi_r: s.phi_r,
        }
    }

    /// What vehicle `i`'s telemetry at the current tick tells of it: [`World::telemetry`]'s
    /// position, velocity and course reference as [`Kinematics`], without the telemetry.
    pub fn kinematics(&self, i: usize) -> Kinematics {
        let s = &self.vehicles[i];
        let pos = gps_position(&s.pos, self.seed, i as u32, self.tick, &self.params);
        Kinematics::new(i as u32, pos, s.ground_velocity(), s.phi_r)
    }

    /// The track of every planned intruder, in flight or not, as the sim publishes it.
    pub fn intruder_tracks(&self) -> Vec<IntruderTrack> {
        self.intruder
            .iter()
            .map(|k| {
                let v = k.velocity(&self.params);
                let pos = if k.active() { k.pos } else { Vector3::zeros() };
                let active = if k.active() { 1.0 } else { 0.0 };
                IntruderTrack {
                    row: [pos.x, pos.y, pos.z, v.x, v.y, v.z, active],
                    approach: k.approach,
                }
            })
            .collect()
    }

    /// Positions of the intruders in flight.
    pub fn intruder_positions(&self) -> Vec<Vector3<f64>> {
        let mut out = Vec::new();
        self.intruder_positions_into(&mut out);
        out
    }

    /// [`World::intruder_positions`] into a buffer the caller reuses from tick to tick.
    pub fn intruder_positions_into(&self, out: &mut Vec<Vector3<f64>>) {
        out.clear();
        out.extend(self.intruder.iter().filter(|k| k.active()).map(|k| k.pos));
    }

    /// Integrate from the current tick to the next with one command per vehicle (without wind,
    /// four vehicles at a time in SIMD lanes, [`substeps_side_by_side`]: the same bits).
    pub fn step(&mut self, commands: &[Decision]) {
        // With no intruder flying during the tick, the vehicles do not interact within it: each
        // is taken through all its substeps at once, with the same operations in the same order,
        // so the same bits (test `vehicle_by_vehicle_substeps_give_the_step_by_step_bits`). The
        // idle test is monotone in time, so the tick's last substep decides.
        let last = self.time() + self.consts.substeps.saturating_sub(1) as f64 * self.consts.h;
        let vehicle_by_vehicle = self.intruder.as_ref().is_none_or(|x| x.idle_at(last));
        self.step_with(commands, vehicle_by_vehicle);
    }

    /// [`World::step`], taking the vehicles through the tick's substeps vehicle by vehicle or
    /// substep by substep (the swarm's barycentre for the intruder at each).
    fn step_with(&mut self, commands: &[Decision], vehicle_by_vehicle: bool) {
        assert_eq!(
            commands.len(),
            self.vehicles.len(),
            "one command per vehicle"
        );
        let substeps = self.consts.substeps;
        let t0 = self.time();
        let h = self.consts.h;
        if vehicle_by_vehicle {
            // Without wind (no gusts to draw), four vehicles at a time, one to a lane
            // (`substeps_side_by_side`: the bits each gets alone); the others one at a time.
            let in_lanes = if self.consts.wind_kick == 0.0 {
                self.vehicles.len() / RUNS * RUNS
            } else {
                0
            };
            let (fours, rest) = self.vehicles.split_at_mut(in_lanes);
            let (four_commands, rest_commands) = commands.split_at(in_lanes);
            let (fours, _) = fours.as_chunks_mut::<RUNS>();
            for (v, cmd) in fours.iter_mut().zip(four_commands.as_chunks::<RUNS>().0) {
                let [a, b, c, d] = v;
                substeps_side_by_side(
                    [a, b, c, d],
                    cmd.each_ref(),
                    [&self.consts; RUNS],
                    substeps,
                    None,
                );
            }
            for (i, (v, c)) in rest.iter_mut().zip(rest_commands).enumerate() {
                let i = in_lanes + i;
                let mut mid = MidCourse::of_tick(v.phi_r, c.omega, h, substeps);
                for s in 0..substeps as u64 {
                    integrate_step_at(v, c, &mid, &self.consts);
                    mid.advance();
                    gust_step(v, self.seed, i as u32, self.physics_step + s, &self.consts);
                }
            }
            self.physics_step += substeps as u64;
            self.tick += 1;
            return;
        }
        self.mid.clear();
        self.mid.extend(
            self.vehicles
                .iter()
                .zip(commands)
                .map(|(v, c)| MidCourse::of_tick(v.phi_r, c.omega, h, substeps)),
        );
        for s in 0..substeps {
            let vehicles = &self.vehicles;
            intruder_substep(
                &mut self.intruder,
                &self.params,
                (t0 + s as f64 * h, h),
                vehicles.len(),
                || vehicles.iter().map(|v| v.pos).sum(),
                || vehicles.iter().map(|v| v.ground_velocity()).sum(),
            );
            for (i, ((v, c), mid)) in self
                .vehicles
                .iter_mut()
                .zip(commands)
                .zip(self.mid.iter_mut())
                .enumerate()
            {
                integrate_step_at(v, c, mid, &self.consts);
                mid.advance();
                gust_step(v, self.seed, i as u32, self.physics_step, &self.consts);
            }
            self.physics_step += 1;
        }
        self.tick += 1;
    }

    /// [`World::step`] for [`RUNS`] worlds at once (runs side by side): each gets, bit for bit,
    /// what its own step gives it. Worlds of one size whose tick has the same number of physics
    /// steps and no wind go through [`substeps_side_by_side`], one vehicle of each world at a
    /// time, and then, where an intruder flies, the intruders' steps; the others step alone.
    pub fn step_side_by_side(worlds: [&mut World; RUNS], commands: [&[Decision]; RUNS]) {
        let substeps = worlds[0].consts.substeps;
        let together = worlds.iter().all(|w| {
            w.n() == worlds[0].n() && w.consts.substeps == substeps && w.consts.wind_kick == 0.0
        });
        if !together {
            for (w, c) in worlds.into_iter().zip(commands) {
                w.step(c);
            }
            return;
        }
        let flying = worlds.iter().any(|w| {
            let last = w.time() + substeps.saturating_sub(1) as f64 * w.consts.h;
            w.intruder.as_ref().is_some_and(|x| !x.idle_at(last))
        });
        let h = worlds.each_ref().map(|w| w.consts.h);
        let t0 = worlds.each_ref().map(|w| w.time());
        let [w0, w1, w2, w3] = worlds;
        // While an intruder flies, it reads its swarm's barycentre at every substep. The vehicles
        // do not read the intruder within a tick, so they still go through the whole tick one at
        // a time, adding their positions (and velocities) at each substep to that substep's sums;
        // the intruders' steps follow, substep by substep, as `World::step` interleaves them.
        let mut sums = std::mem::take(&mut w0.sums);
        sums.clear();
        if flying {
            sums.resize(substeps, SubstepSums::default());
        }
        // `i` indexes the four worlds' vehicles and commands at once.
        #[allow(clippy::needless_range_loop)]
        for i in 0..w0.n() {
            let cmd = std::array::from_fn(|r| &commands[r][i]);
            let c = [&w0.consts, &w1.consts, &w2.consts, &w3.consts];
            substeps_side_by_side(
                [
                    &mut w0.vehicles[i],
                    &mut w1.vehicles[i],
                    &mut w2.vehicles[i],
                    &mut w3.vehicles[i],
                ],
                cmd,
                c,
                substeps,
                flying.then_some(&mut sums[..]),
            );
        }
        for (r, w) in [&mut *w0, w1, w2, w3].into_iter().enumerate() {
            for (s, sum) in sums.iter().enumerate() {
                intruder_substep(
                    &mut w.intruder,
                    &w.params,
                    (t0[r] + s as f64 * h[r], h[r]),
                    w.vehicles.len(),
                    || sum.position(r),
                    || sum.velocity(r),
                );
            }
            w.physics_step += substeps as u64;
            w.tick += 1;
        }
        w0.sums = sums;
    }

    /// True positions of every vehicle.
    pub fn positions(&self) -> Vec<Vector3<f64>> {
        self.vehicles.iter().map(|v| v.pos).collect()
    }

    /// True velocities over ground of every vehicle.
    pub fn ground_velocities(&self) -> Vec<Vector3<f64>> {
        self.vehicles.iter().map(|v| v.ground_velocity()).collect()
    }
}

/// The intruder's physics step at time `t` (of length `h`), if it flies then, given the sums of
/// the `n` vehicles' positions and, for the step that starts an approach (the one that reads the
/// swarm's mean course), of their velocities over ground; neither is computed otherwise.
fn intruder_substep(
    intruder: &mut Option<IntruderPath>,
    p: &Params,
    (t, h): (f64, f64),
    n: usize,
    position_sum: impl FnOnce() -> Vector3<f64>,
    velocity_sum: impl FnOnce() -> Vector3<f64>,
) {
    let Some(intruder) = intruder.as_mut().filter(|x| !x.idle_at(t)) else {
        return;
    };
    let b = position_sum() / n as f64;
    let course = if intruder.starts_at(t) {
        let vel = velocity_sum();
        libm::atan2(vel.y, vel.x)
    } else {
        f64::NAN
    };
    intruder.step(t, h, &b, course, p);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vehicle_by_vehicle_substeps_give_the_step_by_step_bits() {
        // Without wind the vehicles go four at a time in lanes and the rest one by one: swarms
        // of 2 to 9 cover no lanes, lanes alone and lanes with one to three left over.
        let cases = [
            (0.0, 0.5, 0.05),
            (0.3, 0.5, 0.05),
            (0.3, 0.05, 0.05),
            (0.0, 0.2, 0.05),
            (0.0, 0.05, 0.05),
        ];
        for ((sigma_wind, dt_c, h), n) in
            cases.into_iter().flat_map(|c| (2..10).map(move |n| (c, n)))
        {
            let p = Params {
                sigma_wind,
                dt_c,
                h,
                t_share: dt_c,
                ..Params::default()
            };
            let sc = Scenario::steady(n, 20.0, p);
            let mut fast = World::new(&sc, 5).expect("valid scenario");
            let mut slow = fast.clone();
            for tick in 0..40u32 {
                let commands: Vec<Decision> = (0..n as u32)
                    .map(|i| Decision {
                        omega: 0.3 * libm::sin((tick * 7 + i) as f64),
                        v_cmd: 1.0 + 0.2 * libm::cos(i as f64 * 0.7),
                        vz_cmd: 0.1 * libm::cos((tick + i) as f64),
                        ..Decision::default()
                    })
                    .collect();
                fast.step_with(&commands, true);
                slow.step_with(&commands, false);
                assert_eq!(
                    fast.vehicles, slow.vehicles,
                    "wind {sigma_wind}, dt_c {dt_c}, {n} vehicles, tick {tick}"
                );
                assert_eq!(
                    (fast.physics_step, fast.tick),
                    (slow.physics_step, slow.tick)
                );
            }
        }
    }
}
