//! Vehicle dynamics (docs/model.md section 6): the paper's first-order model `tau v' + v = v_cmd`,
//! integrated exactly over each physics step, a course reference turning at the commanded rate,
//! wind gusts (Ornstein-Uhlenbeck per axis) and GPS noise on what the agents observe.

use nalgebra::Vector3;

use crate::decision::Decision;
use crate::geometry::wrap;
use crate::params::Params;
use crate::rng::{Draws, Purpose};

/// The true state of one vehicle, owned by the simulator.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VehicleState {
    pub pos: Vector3<f64>,
    /// Velocity through the air, the one the autopilot's first-order response acts on.
    pub vel: Vector3<f64>,
    /// Course reference `phi_r`, turning at the commanded rate; never reset to the measured course.
    pub phi_r: f64,
    /// Wind gust velocity, added to the air velocity to move over ground.
    pub wind: Vector3<f64>,
}

impl VehicleState {
    /// Velocity over ground: what GPS measures and the metrics use.
    pub fn ground_velocity(&self) -> Vector3<f64> {
        self.vel + self.wind
    }
}

/// Constants of one physics step, computed once per run rather than per agent and step.
#[derive(Clone, Copy, Debug)]
pub struct StepConstants {
    pub h: f64,
    pub tau: f64,
    /// `exp(-h / tau)`.
    pub decay: f64,
    /// `tau (1 - exp(-h / tau))`.
    pub lag: f64,
    /// OU gust decay `exp(-h / tau_wind)` and innovation std `sigma_wind sqrt(1 - decay^2)`.
    pub wind_decay: f64,
    pub wind_kick: f64,
}

impl StepConstants {
    pub fn new(p: &Params) -> Self {
        let decay = libm::exp(-p.h / p.tau);
        let wind_decay = libm::exp(-p.h / p.tau_wind);
        StepConstants {
            h: p.h,
            tau: p.tau,
            decay,
            lag: p.tau * (1.0 - decay),
            wind_decay,
            wind_kick: p.sigma_wind * (1.0 - wind_decay * wind_decay).sqrt(),
        }
    }
}

/// `(cos, sin)` of the course reference at the middle of successive physics steps of one control
/// tick. Within a tick `phi_r` turns at the constant commanded rate, so each step's mid-course is
/// the previous one rotated by `omega h`: one complex multiplication instead of a `sin_cos` per
/// step (rounding differences stay near 1e-16 over a tick).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MidCourse {
    cos: f64,
    sin: f64,
    cos_step: f64,
    sin_step: f64,
}

impl MidCourse {
    /// The mid-course of the first step of a tick starting at `phi_r`, turning at `omega`.
    pub fn new(phi_r: f64, omega: f64, h: f64) -> Self {
        let (sin, cos) = libm::sincos(phi_r + 0.5 * omega * h);
        let (sin_step, cos_step) = libm::sincos(omega * h);
        MidCourse {
            cos,
            sin,
            cos_step,
            sin_step,
        }
    }

    /// [`MidCourse::new`] for a tick of one physics step: the rotation to a next step, never
    /// used, is left out (one `sin_cos` less).
    pub fn single(phi_r: f64, omega: f64, h: f64) -> Self {
        let (sin, cos) = libm::sincos(phi_r + 0.5 * omega * h);
        MidCourse {
            cos,
            sin,
            cos_step: 1.0,
            sin_step: 0.0,
        }
    }

    /// Move on to the next step.
    #[inline]
    pub fn advance(&mut self) {
        let cos = self.cos * self.cos_step - self.sin * self.sin_step;
        self.sin = self.sin * self.cos_step + self.cos * self.sin_step;
        self.cos = cos;
    }
}

/// One exact step of `tau v' + v = v_cmd` over `h`, with `v_cmd` taken at the middle of the step
/// and the course reference advanced exactly:
/// `v(t+h) = v_cmd + (v - v_cmd) e^{-h/tau}`, `u(t+h) = u + v_cmd h + (v - v_cmd) tau (1 - e^{-h/tau})`.
#[inline]
pub fn integrate_step(s: &mut VehicleState, cmd: &Decision, c: &StepConstants) {
    let mid = MidCourse::new(s.phi_r, cmd.omega, c.h);
    integrate_step_at(s, cmd, &mid, c);
}

/// [`integrate_step`] with the mid-step course given (the world's step loop rotates it).
#[inline]
pub fn integrate_step_at(s: &mut VehicleState, cmd: &Decision, mid: &MidCourse, c: &StepConstants) {
    let (sin_m, cos_m) = (mid.sin, mid.cos);
    let v_cmd = Vector3::new(cmd.v_cmd * cos_m, cmd.v_cmd * sin_m, cmd.vz_cmd);
    let gap = s.vel - v_cmd;
    s.pos += v_cmd * c.h + gap * c.lag + s.wind * c.h;
    s.vel = v_cmd + gap * c.decay;
    s.phi_r = wrap(s.phi_r + cmd.omega * c.h);
}

/// Advance the gust of vehicle `id` over physics step `step` (exact OU update).
#[inline]
pub fn gust_step(s: &mut VehicleState, seed: u64, id: u32, step: u64, c: &StepConstants) {
    if c.wind_kick == 0.0 {
        return;
    }
    let kick = Vector3::from(Draws::at(seed, Purpose::Wind, id, 0, step).normal3()) * c.wind_kick;
    s.wind = s.wind * c.wind_decay + kick;
}

/// A stationary gust to start from, so runs begin in the wind's steady state.
pub fn initial_gust(seed: u64, id: u32, p: &Params) -> Vector3<f64> {
    if p.sigma_wind == 0.0 {
        return Vector3::zeros();
    }
    Vector3::from(Draws::at(seed, Purpose::Wind, id, 1, 0).normal3()) * p.sigma_wind
}

/// The position of vehicle `id` as its GPS reports it at control tick `tick`.
#[inline]
pub fn gps_position(pos: &Vector3<f64>, seed: u64, id: u32, tick: u64, p: &Params) -> Vector3<f64> {
    if p.sigma_gps == 0.0 {
        return *pos;
    }
    pos + Vector3::from(Draws::at(seed, Purpose::Gps, id, 0, tick).normal3()) * p.sigma_gps
}

/// The position set-point a real autopilot would get for this command: `u + v_cmd T` with
/// time-to-target `T` (the paper's interface).
pub fn setpoint(s: &VehicleState, cmd: &Decision, time_to_target: f64) -> Vector3<f64> {
    let (sin_p, cos_p) = libm::sincos(s.phi_r);
    s.pos + Vector3::new(cmd.v_cmd * cos_p, cmd.v_cmd * sin_p, cmd.vz_cmd) * time_to_target
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    #[test]
    fn test_exact_integrator_matches_fine_euler() {
        let p = Params::default();
        let c = StepConstants::new(&p);
        let cmd = Decision {
            omega: 0.3,
            v_cmd: 1.4,
            vz_cmd: -0.2,
            ..Decision::default()
        };
        let start = VehicleState {
            pos: Vector3::new(1.0, 2.0, 10.0),
            vel: Vector3::new(-0.5, 0.8, 0.3),
            phi_r: 0.7,
            wind: Vector3::zeros(),
        };
        let mut exact = start;
        integrate_step(&mut exact, &cmd, &c);

        // Euler on tau v' + v = v_cmd with v_cmd held at the middle-of-step course, as the
        // exact step assumes.
        let n = 1_000_000;
        let dt = p.h / n as f64;
        let phi_mid = start.phi_r + 0.5 * cmd.omega * p.h;
        let v_cmd = Vector3::new(
            cmd.v_cmd * phi_mid.cos(),
            cmd.v_cmd * phi_mid.sin(),
            cmd.vz_cmd,
        );
        let (mut u, mut v) = (start.pos, start.vel);
        for _ in 0..n {
            let dv = (v_cmd - v) / p.tau;
            u += (v + 0.5 * dv * dt) * dt;
            v += dv * dt;
        }
        assert!((exact.vel - v).norm() < 1e-6, "{:?} vs {:?}", exact.vel, v);
        assert!((exact.pos - u).norm() < 1e-6, "{:?} vs {:?}", exact.pos, u);
        assert!((exact.phi_r - (0.7 + 0.3 * p.h)).abs() < 1e-15);
    }

    #[test]
    fn rotated_mid_course_stays_on_the_exact_course() {
        let (phi, omega, h) = (2.9, 1.7, 0.05);
        let mut mid = MidCourse::new(phi, omega, h);
        for step in 0..100 {
            let exact = phi + omega * h * (step as f64 + 0.5);
            assert!((mid.cos - exact.cos()).abs() < 1e-13 && (mid.sin - exact.sin()).abs() < 1e-13);
            mid.advance();
        }
    }

    #[test]
    fn test_velocity_relaxes_to_command_with_time_constant_tau() {
        let p = Params::default();
        let c = StepConstants::new(&p);
        let cmd = Decision {
            omega: 0.0,
            v_cmd: 2.0,
            vz_cmd: 0.0,
            ..Decision::default()
        };
        let mut s = VehicleState {
            pos: Vector3::zeros(),
            vel: Vector3::zeros(),
            phi_r: 0.0,
            wind: Vector3::zeros(),
        };
        let steps = (p.tau / p.h).round() as usize;
        for _ in 0..steps {
            integrate_step(&mut s, &cmd, &c);
        }
        let t = steps as f64 * p.h;
        assert!((s.vel.x - 2.0 * (1.0 - (-t / p.tau).exp())).abs() < 1e-12);
    }

    #[test]
    fn test_gusts_have_the_requested_spread() {
        let p = Params {
            sigma_wind: 0.3,
            ..Params::default()
        };
        let c = StepConstants::new(&p);
        let mut s = VehicleState {
            pos: Vector3::zeros(),
            vel: Vector3::zeros(),
            phi_r: 0.0,
            wind: initial_gust(1, 0, &p),
        };
        let (mut sum2, n) = (0.0, 200_000u64);
        for step in 0..n {
            gust_step(&mut s, 1, 0, step, &c);
            sum2 += s.wind.x * s.wind.x;
        }
        let std = (sum2 / n as f64).sqrt();
        assert!((std - 0.3).abs() < 0.03, "gust std {std}");
    }
}
