//! Intruders: how an agent avoids one, and the path an intruder flies (docs/model.md section 5).
//!
//! An intruder is never a social neighbour and never among the influential ones: it acts only
//! through the avoidance terms below.

use nalgebra::Vector3;

use crate::exp::{exp, exp1};
use crate::geometry::{tanh_with, viewing_angle, weighted_distance, Kinematics};
use crate::params::Params;
use crate::run_lanes::RUNS;

/// Course term away from intruder k, with the \[fix\] sign that turns i away from it:
/// `-g_rep sin(psi) (1 + cos(psi)) exp(-(d / l_rep)^2)`.
#[inline]
pub fn intruder_course(i: &Kinematics, intruder: &Vector3<f64>, p: &Params) -> f64 {
    intruder_course_with(i, intruder, p, exp1)
}

/// [`intruder_course`] with the given `exp`.
#[inline(always)]
fn intruder_course_with(
    i: &Kinematics,
    intruder: &Vector3<f64>,
    p: &Params,
    exp: impl Fn(f64) -> f64,
) -> f64 {
    let (cos_psi, sin_psi) = viewing_angle(i, intruder);
    let r = weighted_distance(&i.pos, intruder, p.sigma_z) / p.l_rep;
    -p.g_rep * sin_psi * (1.0 + cos_psi) * exp(-r * r)
}

/// Climb term: `g_zi tanh(dz_ik / a_z) exp(-(d / l_z)^2)`, `dz_ik = z_i - z_k`: climbs when above.
#[inline]
pub fn intruder_climb(i: &Kinematics, intruder: &Vector3<f64>, p: &Params) -> f64 {
    intruder_climb_with(i, intruder, p, exp1)
}

/// [`intruder_climb`] with the given `exp`.
#[inline(always)]
fn intruder_climb_with(
    i: &Kinematics,
    intruder: &Vector3<f64>,
    p: &Params,
    exp: impl Fn(f64) -> f64 + Copy,
) -> f64 {
    let r = weighted_distance(&i.pos, intruder, p.sigma_z) / p.l_z;
    p.g_zi * tanh_with((i.pos.z - intruder.z) / p.a_z, exp) * exp(-r * r)
}

/// [`intruder_course`] and [`intruder_climb`] of one agent and its intruder in each of [`RUNS`]
/// runs, one run to a lane: the same bits. Where the CPU has AVX2 and FMA, the lanes go through
/// the lane loops' `exp` in one function compiled for them, rather than one call of
/// [`exp1`] for each of the three exponentials of each lane.
#[inline]
pub fn avoidance_side_by_side(
    i: [&Kinematics; RUNS],
    intruder: [&Vector3<f64>; RUNS],
    p: [&Params; RUNS],
) -> ([f64; RUNS], [f64; RUNS]) {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the CPU has AVX2 and FMA, checked just above.
            return unsafe { avoidance_avx2(i, intruder, p) };
        }
    }
    (
        std::array::from_fn(|r| intruder_course(i[r], intruder[r], p[r])),
        std::array::from_fn(|r| intruder_climb(i[r], intruder[r], p[r])),
    )
}

/// [`avoidance_side_by_side`] compiled for AVX2 and FMA: [`exp`] there is the function that
/// [`exp1`] calls on such a CPU, so the bits are the same.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn avoidance_avx2(
    i: [&Kinematics; RUNS],
    intruder: [&Vector3<f64>; RUNS],
    p: [&Params; RUNS],
) -> ([f64; RUNS], [f64; RUNS]) {
    let (mut course, mut climb) = ([0.0; RUNS], [0.0; RUNS]);
    for r in 0..RUNS {
        course[r] = intruder_course_with(i[r], intruder[r], p[r], exp);
        climb[r] = intruder_climb_with(i[r], intruder[r], p[r], exp);
    }
    (course, climb)
}

/// Where an intruder is in its cycle of approaches.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Phase {
    /// Not in the arena; the next approach starts at `until`.
    Waiting { until: f64 },
    /// Steering at the swarm barycentre.
    Inbound,
    /// Within `d_lock` once: holding its heading until `R_I` beyond the barycentre; with the
    /// heading's cosine and sine, taken once.
    Locked { cos: f64, sin: f64 },
    /// No more approaches.
    Done,
}

/// An intruder flying repeated approaches at the swarm (scenario "intruder").
#[derive(Clone, Debug, PartialEq)]
pub struct IntruderPath {
    pub pos: Vector3<f64>,
    pub heading: f64,
    pub phase: Phase,
    /// Index of the current (or last) approach; -1 before the first.
    pub approach: i64,
    /// Attack angles in radians, cycled over approaches (0 = frontal).
    pub attack_angles: Vec<f64>,
    /// Number of approaches to fly; 0 = unlimited.
    pub approaches: u64,
}

impl IntruderPath {
    pub fn new(start: f64, attack_angles: Vec<f64>, approaches: u64) -> Self {
        let angles = if attack_angles.is_empty() {
            vec![0.0]
        } else {
            attack_angles
        };
        IntruderPath {
            pos: Vector3::new(f64::NAN, f64::NAN, f64::NAN),
            heading: 0.0,
            phase: Phase::Waiting { until: start },
            approach: -1,
            attack_angles: angles,
            approaches,
        }
    }

    /// True while the intruder is in flight (agents react to it).
    pub fn active(&self) -> bool {
        matches!(self.phase, Phase::Inbound | Phase::Locked { .. })
    }

    /// The attack angle of the current approach.
    pub fn attack_angle(&self) -> f64 {
        let n = self.attack_angles.len() as i64;
        self.attack_angles[self.approach.max(0).rem_euclid(n) as usize]
    }

    /// Whether a step at time `t` would change nothing: done, or waiting for a later start.
    pub fn idle_at(&self, t: f64) -> bool {
        match self.phase {
            Phase::Done => true,
            Phase::Waiting { until } => t + 1e-9 < until,
            Phase::Inbound | Phase::Locked { .. } => false,
        }
    }

    /// Whether a step at time `t` starts an approach, the one step that reads the swarm's mean
    /// course.
    pub fn starts_at(&self, t: f64) -> bool {
        matches!(self.phase, Phase::Waiting { until } if t + 1e-9 >= until)
    }

    /// Advance by one physics step of length `h` ending at time `t_end`, given the swarm
    /// barycentre and mean course at the start of the step.
    pub fn step(
        &mut self,
        t: f64,
        h: f64,
        barycentre: &Vector3<f64>,
        mean_course: f64,
        p: &Params,
    ) {
        match self.phase {
            Phase::Done => {}
            Phase::Waiting { until } => {
                if t + 1e-9 >= until {
                    if self.approaches != 0 && (self.approach + 1) as u64 >= self.approaches {
                        self.phase = Phase::Done;
                        return;
                    }
                    self.approach += 1;
                    let bearing = mean_course + self.attack_angle();
                    self.pos = Vector3::new(
                        barycentre.x + p.r_i * libm::cos(bearing),
                        barycentre.y + p.r_i * libm::sin(bearing),
                        p.z_i,
                    );
                    self.heading =
                        libm::atan2(barycentre.y - self.pos.y, barycentre.x - self.pos.x);
                    self.phase = Phase::Inbound;
                }
            }
            Phase::Inbound => {
                let dx = barycentre.x - self.pos.x;
                let dy = barycentre.y - self.pos.y;
                let lock = libm::hypot(dx, dy) < p.d_lock;
                if !lock {
                    self.heading = libm::atan2(dy, dx);
                }
                let (cos, sin) = self.direction();
                if lock {
                    self.phase = Phase::Locked { cos, sin };
                }
                self.fly(h, p, (cos, sin));
            }
            Phase::Locked {
                cos: cos_h,
                sin: sin_h,
            } => {
                self.fly(h, p, (cos_h, sin_h));
                let ox = self.pos.x - barycentre.x;
                let oy = self.pos.y - barycentre.y;
                let away = ox * cos_h + oy * sin_h > 0.0;
                if away && libm::hypot(ox, oy) >= p.r_i {
                    self.phase = Phase::Waiting {
                        until: t + h + p.t_pause,
                    };
                    self.pos = Vector3::new(f64::NAN, f64::NAN, f64::NAN);
                }
            }
        }
    }

    /// The heading's `(cos, sin)`: held since the lock, else one `sincos` (the same bits as
    /// `cos` and `sin` apart: test `sincos_gives_cos_and_sins_bits`).
    fn direction(&self) -> (f64, f64) {
        match self.phase {
            Phase::Locked { cos, sin } => (cos, sin),
            _ => {
                let (sin, cos) = libm::sincos(self.heading);
                (cos, sin)
            }
        }
    }

    /// One step of length `h` along the heading whose `(cos, sin)` is given.
    fn fly(&mut self, h: f64, p: &Params, (cos_h, sin_h): (f64, f64)) {
        self.pos.x += p.v_i * h * cos_h;
        self.pos.y += p.v_i * h * sin_h;
        self.pos.z = p.z_i;
    }

    /// Velocity of the intruder (zero when not in flight).
    pub fn velocity(&self, p: &Params) -> Vector3<f64> {
        if self.active() {
            let (cos_h, sin_h) = self.direction();
            Vector3::new(p.v_i * cos_h, p.v_i * sin_h, 0.0)
        } else {
            Vector3::zeros()
        }
    }
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    fn me() -> Kinematics {
        Kinematics::new(
            0,
            Vector3::new(0.0, 0.0, 10.0),
            Vector3::new(1.0, 0.0, 0.0),
            0.0,
        )
    }

    proptest::proptest! {
        /// The four lanes' avoidance terms are each lane's own, bit for bit: intruders near and
        /// far, above and below, on the agent itself, with each run's own constants.
        #[test]
        fn avoidance_side_by_side_gives_each_lanes_bits(
            lanes in proptest::collection::vec((
                proptest::array::uniform3(-50.0..50.0f64),
                proptest::array::uniform3(-2.0..2.0f64),
                proptest::prop_oneof![
                    proptest::array::uniform3(-60.0..60.0f64),
                    proptest::strategy::Just([0.0; 3]),
                ],
                (0.5..8.0f64, 0.5..4.0f64, 0.5..3.0f64),
            ), RUNS),
        ) {
            let mut agents = Vec::new();
            let (mut intruders, mut params) = (Vec::new(), Vec::new());
            for &(pos, vel, offset, (l_rep, sigma_z, a_z)) in &lanes {
                let pos = Vector3::from(pos);
                agents.push(Kinematics::new(0, pos, Vector3::from(vel), 0.3));
                intruders.push(pos + Vector3::from(offset));
                params.push(Params { l_rep, sigma_z, a_z, ..Params::default() });
            }
            let (course, climb) = avoidance_side_by_side(
                std::array::from_fn(|r| &agents[r]),
                std::array::from_fn(|r| &intruders[r]),
                std::array::from_fn(|r| &params[r]),
            );
            for r in 0..RUNS {
                let (i, k, p) = (&agents[r], &intruders[r], &params[r]);
                proptest::prop_assert_eq!(course[r].to_bits(), intruder_course(i, k, p).to_bits());
                proptest::prop_assert_eq!(climb[r].to_bits(), intruder_climb(i, k, p).to_bits());
            }
        }
    }

    /// `fly` and `velocity` take the heading's cosine and sine from one `sincos`: the same bits
    /// as the `libm` crate's `cos` and `sin` apart, which the path used before.
    #[test]
    fn sincos_gives_cos_and_sins_bits() {
        use std::f64::consts::{FRAC_PI_4, PI};
        let mut state = 0x9E37_79B9_7F4A_7C15u64;
        let mut cases = vec![0.0, -0.0, PI, -PI, 1e-300, -1e-300, 1e300, -1e300, 1e22];
        for _ in 0..200_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            cases.push((u - 0.5) * 2.0 * PI); // headings from atan2
            cases.push((u - 0.5) * 1e4);
            // Near the octant boundaries where the reduction changes its branch.
            let octant = ((state >> 3) % 17) as f64 - 8.0;
            cases.push(octant * FRAC_PI_4 + (u - 0.5) * 1e-9);
        }
        for a in cases {
            let (s, c) = libm::sincos(a);
            assert_eq!(
                (s.to_bits(), c.to_bits()),
                (libm::sin(a).to_bits(), libm::cos(a).to_bits()),
                "{a:e}"
            );
        }
        for a in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            let (s, c) = libm::sincos(a);
            assert!(s.is_nan() && c.is_nan() && libm::sin(a).is_nan() && libm::cos(a).is_nan());
        }
    }

    #[test]
    fn test_intruder_ahead_left_turns_agent_right() {
        let p = Params::default();
        assert!(intruder_course(&me(), &Vector3::new(2.0, 1.5, 10.0), &p) < 0.0);
        assert!(intruder_course(&me(), &Vector3::new(2.0, -1.5, 10.0), &p) > 0.0);
    }

    #[test]
    fn test_intruder_one_metre_below_makes_agent_climb() {
        let p = Params::default();
        assert!(intruder_climb(&me(), &Vector3::new(0.5, 0.0, 9.0), &p) > 0.0);
        assert!(intruder_climb(&me(), &Vector3::new(0.5, 0.0, 11.0), &p) < 0.0);
    }

    #[test]
    fn test_frontal_approach_starts_ahead_and_passes_through_the_swarm() {
        let p = Params::default();
        let mut path = IntruderPath::new(0.0, vec![0.0], 1);
        let b = Vector3::new(0.0, 0.0, 10.0);
        path.step(0.0, 0.05, &b, 0.0, &p);
        assert!(path.active());
        assert!(
            (path.pos.x - p.r_i).abs() < 1e-12 && path.pos.y.abs() < 1e-12,
            "starts straight ahead"
        );
        let mut t = 0.05;
        let mut closest = f64::INFINITY;
        while path.active() && t < 100.0 {
            path.step(t, 0.05, &b, 0.0, &p);
            if path.active() {
                closest = closest.min(path.pos.x.hypot(path.pos.y));
            }
            t += 0.05;
        }
        assert!(closest < 0.1, "flies through the barycentre: {closest}");
        assert!(matches!(path.phase, Phase::Waiting { .. }));
        // The approach took (2 R_I) / V_I.
        assert!((t - 2.0 * p.r_i / p.v_i).abs() < 0.2, "took {t}");
        path.step(t + p.t_pause + 1.0, 0.05, &b, 0.0, &p);
        assert_eq!(path.phase, Phase::Done, "one approach only");
    }

    #[test]
    fn a_locked_intruder_flies_and_reports_its_headings_sine_and_cosine() {
        // A barycentre that drifts, so that the heading changes until the lock; after it, every
        // step and the velocity use the held cosine and sine, the bits of the heading's own.
        let p = Params::default();
        let mut path = IntruderPath::new(0.0, vec![0.7], 1);
        let (mut t, mut locked_steps) = (0.0, 0);
        while t < 100.0 {
            let b = Vector3::new(0.01 * t, -0.02 * t, 10.0);
            let before = path.pos;
            path.step(t, 0.05, &b, 0.3, &p);
            if let Phase::Locked { cos, sin } = path.phase {
                locked_steps += 1;
                let (s, c) = libm::sincos(path.heading);
                assert_eq!((cos.to_bits(), sin.to_bits()), (c.to_bits(), s.to_bits()));
                let v = path.velocity(&p);
                assert_eq!(
                    (v.x.to_bits(), v.y.to_bits()),
                    ((p.v_i * c).to_bits(), (p.v_i * s).to_bits())
                );
                let step = (before.x + p.v_i * 0.05 * c, before.y + p.v_i * 0.05 * s);
                assert_eq!(
                    (path.pos.x.to_bits(), path.pos.y.to_bits()),
                    (step.0.to_bits(), step.1.to_bits())
                );
            }
            t += 0.05;
        }
        assert!(locked_steps > 100, "{locked_steps} steps locked");
    }
}
