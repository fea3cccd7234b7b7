//! Vehicle dynamics (docs/model.md section 6): the paper's first-order model `tau v' + v = v_cmd`,
//! integrated exactly over each physics step, a course reference turning at the commanded rate,
//! wind gusts (Ornstein-Uhlenbeck per axis) and GPS noise on what the agents observe.

use nalgebra::Vector3;

use crate::decision::Decision;
use crate::geometry::wrap;
use crate::params::Params;
use crate::rng::{Draws, Purpose};
use crate::run_lanes::RUNS;
#[cfg(target_arch = "x86_64")]
use crate::trig::sincos_avx2;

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
    /// Physics steps per control tick, [`Params::substeps`] (neither `dt_c` nor `h` can be
    /// scheduled).
    pub substeps: usize,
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
            substeps: p.substeps(),
        }
    }
}

/// `(cos, sin)` of the course reference at the middle of successive physics steps of one control
/// tick. Within a tick `phi_r` turns at the constant commanded rate, so each step's mid-course is
/// the previous one rotated by `omega h`: one complex multiplication instead of a `sin_cos` per
/// step (rounding differences stay near 1e-16 over a tick).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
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

    /// The mid-course of a tick of `substeps` physics steps: [`MidCourse::new`], or
    /// [`MidCourse::single`] for one step.
    pub fn of_tick(phi_r: f64, omega: f64, h: f64, substeps: usize) -> Self {
        if substeps == 1 {
            MidCourse::single(phi_r, omega, h)
        } else {
            MidCourse::new(phi_r, omega, h)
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

/// A tick's `substeps` physics steps of [`RUNS`] vehicles at once, one run to a lane (runs side
/// by side, `run_lanes.rs`): what [`integrate_step_at`] then [`MidCourse::advance`] give each
/// vehicle alone, step after step, from its [`MidCourse::of_tick`], bit for bit (the same
/// operations, lane by lane; `wrap` by selections, and by [`wrap`] itself in a lane whose angle
/// is more than a turn away; the mid-step course's sines and cosines by
/// `trig::sincos_avx2`). Without wind: the gusts' draws are not in lanes. In AVX2 instructions
/// where the CPU has them, else in portable code; the same bits (no fused operation in either).
///
/// With `sums` (one for each substep), each vehicle's position and velocity over ground at the
/// start of each substep are added to that substep's sums, lane by lane: called for vehicle 0,
/// 1, ... of the swarms in turn, from zeroed sums, this gives the sums a swarm's barycentre and
/// mean course are computed from at each substep, with the additions in vehicle order, as
/// `Iterator::sum` of the vehicles' vectors makes them.
pub fn substeps_side_by_side(
    v: [&mut VehicleState; RUNS],
    cmd: [&Decision; RUNS],
    c: [&StepConstants; RUNS],
    substeps: usize,
    sums: Option<&mut [SubstepSums]>,
) {
    if let Some(sums) = &sums {
        assert!(sums.len() >= substeps, "one sum for each substep");
    }
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the CPU has AVX2, checked just above.
            return unsafe { substeps_side_by_side_avx2(v, cmd, c, substeps, sums) };
        }
    }
    let mid =
        std::array::from_fn(|r| MidCourse::of_tick(v[r].phi_r, cmd[r].omega, c[r].h, substeps));
    let mut x = SubstepLanes::gather(v.each_ref().map(|v| &**v), cmd, mid, c);
    x.substeps(substeps, sums);
    x.scatter(v);
}

/// [`substeps_side_by_side`] where the CPU has AVX2: the lanes gathered, stepped and scattered
/// in one function of AVX2 code, so that the compiler builds the vectors from the vehicles'
/// fields in registers rather than storing them one by one and loading them four at a time.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn substeps_side_by_side_avx2(
    v: [&mut VehicleState; RUNS],
    cmd: [&Decision; RUNS],
    c: [&StepConstants; RUNS],
    substeps: usize,
    sums: Option<&mut [SubstepSums]>,
) {
    let mut x = SubstepLanes::gather(
        v.each_ref().map(|v| &**v),
        cmd,
        [MidCourse::default(); RUNS],
        c,
    );
    x.mid_course_avx2(substeps);
    x.substeps_avx2(substeps, sums);
    x.scatter(v);
}

/// The sums, lane by lane, of the swarms' positions and velocities over ground at the start of
/// one substep ([`substeps_side_by_side`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct SubstepSums {
    pub pos: [[f64; RUNS]; 3],
    pub vel: [[f64; RUNS]; 3],
}

impl SubstepSums {
    /// Swarm r's sum of positions.
    pub fn position(&self, r: usize) -> Vector3<f64> {
        Vector3::new(self.pos[0][r], self.pos[1][r], self.pos[2][r])
    }

    /// Swarm r's sum of velocities over ground.
    pub fn velocity(&self, r: usize) -> Vector3<f64> {
        Vector3::new(self.vel[0][r], self.vel[1][r], self.vel[2][r])
    }
}

/// What a tick's substeps read and write, a lane per vehicle.
#[derive(Clone, Copy, Debug)]
struct SubstepLanes {
    h: [f64; RUNS],
    lag: [f64; RUNS],
    decay: [f64; RUNS],
    v_cmd: [f64; RUNS],
    vz_cmd: [f64; RUNS],
    omega: [f64; RUNS],
    wind: [[f64; RUNS]; 3],
    pos: [[f64; RUNS]; 3],
    vel: [[f64; RUNS]; 3],
    phi_r: [f64; RUNS],
    cos_m: [f64; RUNS],
    sin_m: [f64; RUNS],
    cos_step: [f64; RUNS],
    sin_step: [f64; RUNS],
}

impl SubstepLanes {
    #[inline(always)]
    fn gather(
        v: [&VehicleState; RUNS],
        cmd: [&Decision; RUNS],
        mid: [MidCourse; RUNS],
        c: [&StepConstants; RUNS],
    ) -> Self {
        use std::array::from_fn as lanes;
        SubstepLanes {
            h: lanes(|r| c[r].h),
            lag: lanes(|r| c[r].lag),
            decay: lanes(|r| c[r].decay),
            v_cmd: lanes(|r| cmd[r].v_cmd),
            vz_cmd: lanes(|r| cmd[r].vz_cmd),
            omega: lanes(|r| cmd[r].omega),
            wind: [0, 1, 2].map(|a| lanes(|r| v[r].wind[a])),
            pos: [0, 1, 2].map(|a| lanes(|r| v[r].pos[a])),
            vel: [0, 1, 2].map(|a| lanes(|r| v[r].vel[a])),
            phi_r: lanes(|r| v[r].phi_r),
            cos_m: lanes(|r| mid[r].cos),
            sin_m: lanes(|r| mid[r].sin),
            cos_step: lanes(|r| mid[r].cos_step),
            sin_step: lanes(|r| mid[r].sin_step),
        }
    }

    #[inline(always)]
    fn scatter(&self, v: [&mut VehicleState; RUNS]) {
        let (pos, vel) = (&self.pos, &self.vel);
        for (r, v) in v.into_iter().enumerate() {
            v.pos = Vector3::new(pos[0][r], pos[1][r], pos[2][r]);
            v.vel = Vector3::new(vel[0][r], vel[1][r], vel[2][r]);
            v.phi_r = self.phi_r[r];
        }
    }

    /// The substeps in portable code. Its loops index several arrays by axis or by lane at once.
    #[allow(clippy::needless_range_loop)]
    fn substeps(&mut self, substeps: usize, mut sums: Option<&mut [SubstepSums]>) {
        use std::f64::consts::{PI, TAU};
        let (h, lag, decay) = (self.h, self.lag, self.decay);
        for s in 0..substeps {
            if let Some(sums) = sums.as_deref_mut() {
                let sum = &mut sums[s];
                for a in 0..3 {
                    let (pos, vel, wind) = (self.pos[a], self.vel[a], self.wind[a]);
                    sum.pos[a] = std::array::from_fn(|r| sum.pos[a][r] + pos[r]);
                    sum.vel[a] = std::array::from_fn(|r| sum.vel[a][r] + (vel[r] + wind[r]));
                }
            }
            let target = [
                std::array::from_fn(|r| self.v_cmd[r] * self.cos_m[r]),
                std::array::from_fn(|r| self.v_cmd[r] * self.sin_m[r]),
                self.vz_cmd,
            ];
            for a in 0..3 {
                let (t, w, pos, vel) =
                    (target[a], self.wind[a], &mut self.pos[a], &mut self.vel[a]);
                let gap: [f64; RUNS] = std::array::from_fn(|r| vel[r] - t[r]);
                *pos =
                    std::array::from_fn(|r| pos[r] + (t[r] * h[r] + gap[r] * lag[r] + w[r] * h[r]));
                *vel = std::array::from_fn(|r| t[r] + gap[r] * decay[r]);
            }
            for r in 0..RUNS {
                let turned = self.phi_r[r] + self.omega[r] * h[r];
                let b = turned + PI;
                self.phi_r[r] = if !(-TAU..2.0 * TAU).contains(&b) {
                    wrap(turned)
                } else if b >= TAU {
                    b - TAU - PI
                } else if b < 0.0 {
                    b + TAU - PI
                } else {
                    b - PI
                };
            }
            let (cos_m, sin_m) = (self.cos_m, self.sin_m);
            let (cs, ss) = (self.cos_step, self.sin_step);
            self.cos_m = std::array::from_fn(|r| cos_m[r] * cs[r] - sin_m[r] * ss[r]);
            self.sin_m = std::array::from_fn(|r| sin_m[r] * cs[r] + cos_m[r] * ss[r]);
        }
    }

    /// Every lane's [`MidCourse::of_tick`] in AVX2 instructions, the sines and cosines by
    /// [`sincos_avx2`]: the same operations, the same bits.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn mid_course_avx2(&mut self, substeps: usize) {
        use std::arch::x86_64::*;
        let load = |x: &[f64; RUNS]| _mm256_loadu_pd(x.as_ptr());
        let (phi_r, omega, h) = (load(&self.phi_r), load(&self.omega), load(&self.h));
        let mid = _mm256_add_pd(
            phi_r,
            _mm256_mul_pd(_mm256_mul_pd(_mm256_set1_pd(0.5), omega), h),
        );
        let (sin, cos) = sincos_avx2(mid);
        let (sin_step, cos_step) = if substeps == 1 {
            (_mm256_setzero_pd(), _mm256_set1_pd(1.0))
        } else {
            sincos_avx2(_mm256_mul_pd(omega, h))
        };
        let store = |x: &mut [f64; RUNS], y: __m256d| _mm256_storeu_pd(x.as_mut_ptr(), y);
        store(&mut self.sin_m, sin);
        store(&mut self.cos_m, cos);
        store(&mut self.sin_step, sin_step);
        store(&mut self.cos_step, cos_step);
    }

    /// [`SubstepLanes::substeps`] in AVX2 instructions (the compiler left the portable code half
    /// in scalar registers). Each `_mm256` operation is the portable code's IEEE operation in
    /// every lane, so the bits are the same. The course reference's turns read nothing the motion
    /// reads or writes, so they go in a loop of their own after it: one loop with both held more
    /// values than there are registers, and the positions and velocities went through the stack
    /// at every substep.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn substeps_avx2(&mut self, substeps: usize, sums: Option<&mut [SubstepSums]>) {
        match sums {
            Some(sums) => self.motion_avx2::<true>(substeps, sums),
            None => self.motion_avx2::<false>(substeps, &mut []),
        }
        self.turns_avx2(substeps);
    }

    /// The positions, velocities and heading of [`SubstepLanes::substeps_avx2`], with the sums
    /// (`SUMS`) or without.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    #[allow(clippy::needless_range_loop)]
    unsafe fn motion_avx2<const SUMS: bool>(&mut self, substeps: usize, sums: &mut [SubstepSums]) {
        use std::arch::x86_64::*;
        let load = |x: &[f64; RUNS]| _mm256_loadu_pd(x.as_ptr());
        let store = |x: &mut [f64; RUNS], y: __m256d| _mm256_storeu_pd(x.as_mut_ptr(), y);
        let (h, lag, decay) = (load(&self.h), load(&self.lag), load(&self.decay));
        let (v_cmd, vz_cmd) = (load(&self.v_cmd), load(&self.vz_cmd));
        let wind = self.wind.each_ref().map(load);
        let mut pos = self.pos.each_ref().map(load);
        let mut vel = self.vel.each_ref().map(load);
        let (mut cos_m, mut sin_m) = (load(&self.cos_m), load(&self.sin_m));
        let (cos_step, sin_step) = (load(&self.cos_step), load(&self.sin_step));
        for s in 0..substeps {
            if SUMS {
                let sum = &mut sums[s];
                for a in 0..3 {
                    let added = _mm256_add_pd(load(&sum.pos[a]), pos[a]);
                    store(&mut sum.pos[a], added);
                    let ground = _mm256_add_pd(vel[a], wind[a]);
                    let added = _mm256_add_pd(load(&sum.vel[a]), ground);
                    store(&mut sum.vel[a], added);
                }
            }
            let target = [
                _mm256_mul_pd(v_cmd, cos_m),
                _mm256_mul_pd(v_cmd, sin_m),
                vz_cmd,
            ];
            for a in 0..3 {
                let (t, w) = (target[a], wind[a]);
                let gap = _mm256_sub_pd(vel[a], t);
                let step = _mm256_add_pd(
                    _mm256_add_pd(_mm256_mul_pd(t, h), _mm256_mul_pd(gap, lag)),
                    _mm256_mul_pd(w, h),
                );
                pos[a] = _mm256_add_pd(pos[a], step);
                vel[a] = _mm256_add_pd(t, _mm256_mul_pd(gap, decay));
            }
            let cos = _mm256_sub_pd(
                _mm256_mul_pd(cos_m, cos_step),
                _mm256_mul_pd(sin_m, sin_step),
            );
            sin_m = _mm256_add_pd(
                _mm256_mul_pd(sin_m, cos_step),
                _mm256_mul_pd(cos_m, sin_step),
            );
            cos_m = cos;
        }
        for a in 0..3 {
            store(&mut self.pos[a], pos[a]);
            store(&mut self.vel[a], vel[a]);
        }
        store(&mut self.cos_m, cos_m);
        store(&mut self.sin_m, sin_m);
    }

    /// The course reference's turn at every substep of [`SubstepLanes::substeps_avx2`]:
    /// `wrap(phi_r + omega h)`, in lanes where the turned angle plus pi lies in [-2 pi, 4 pi)
    /// (every angle but a far one), by `wrap` itself in the others.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    #[inline]
    unsafe fn turns_avx2(&mut self, substeps: usize) {
        use std::arch::x86_64::*;
        use std::f64::consts::{PI, TAU};
        let load = |x: &[f64; RUNS]| _mm256_loadu_pd(x.as_ptr());
        let store = |x: &mut [f64; RUNS], y: __m256d| _mm256_storeu_pd(x.as_mut_ptr(), y);
        let (omega, h) = (load(&self.omega), load(&self.h));
        let mut phi_r = load(&self.phi_r);
        let (pi, tau, zero) = (_mm256_set1_pd(PI), _mm256_set1_pd(TAU), _mm256_setzero_pd());
        let (minus_tau, two_tau) = (_mm256_set1_pd(-TAU), _mm256_set1_pd(2.0 * TAU));
        for _ in 0..substeps {
            let turned = _mm256_add_pd(phi_r, _mm256_mul_pd(omega, h));
            let b = _mm256_add_pd(turned, pi);
            // Within [-2 pi, 4 pi) (NaN is not): b - 2 pi from 2 pi up, b + 2 pi below 0, else b.
            let within = _mm256_and_pd(
                _mm256_cmp_pd::<_CMP_GE_OQ>(b, minus_tau),
                _mm256_cmp_pd::<_CMP_LT_OQ>(b, two_tau),
            );
            let above = _mm256_cmp_pd::<_CMP_GE_OQ>(b, tau);
            let x = _mm256_blendv_pd(b, _mm256_sub_pd(b, tau), above);
            let below = _mm256_cmp_pd::<_CMP_LT_OQ>(b, zero);
            let x = _mm256_blendv_pd(x, _mm256_add_pd(b, tau), below);
            phi_r = _mm256_sub_pd(x, pi);
            let far = !_mm256_movemask_pd(within) & 0b1111;
            if far != 0 {
                let (mut ph, mut tu) = ([0.0; RUNS], [0.0; RUNS]);
                store(&mut ph, phi_r);
                store(&mut tu, turned);
                for r in (0..RUNS).filter(|&r| far & (1 << r) != 0) {
                    ph[r] = wrap(tu[r]);
                }
                phi_r = load(&ph);
            }
        }
        store(&mut self.phi_r, phi_r);
    }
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

/// The position of vehicle `id` as its GPS reports it at control tick `tick`. Inlined where it
/// is read, every vehicle at every tick: without GPS noise it is a test and a copy.
#[inline(always)]
pub fn gps_position(pos: &Vector3<f64>, seed: u64, id: u32, tick: u64, p: &Params) -> Vector3<f64> {
    if p.sigma_gps == 0.0 {
        return *pos;
    }
    gps_noisy(pos, seed, id, tick, p)
}

/// [`gps_position`] with GPS noise.
#[inline(never)]
fn gps_noisy(pos: &Vector3<f64>, seed: u64, id: u32, tick: u64, p: &Params) -> Vector3<f64> {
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

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(2000))]

        /// Four vehicles' substeps side by side, each lane with its own step, lag and command,
        /// give what each gets alone from `integrate_step_at` and `MidCourse::advance`, bit
        /// for bit, in the AVX2 copy (where the CPU has it) and the portable one: courses near
        /// the wrap's edges and many turns away included, in a steady wind. The sums at each
        /// substep (added to what earlier vehicles left there) are each vehicle's position and
        /// velocity over ground at the start of that substep, alone.
        #[test]
        fn substeps_side_by_side_give_each_vehicles_own_bits(
            lanes in proptest::collection::vec((
                proptest::array::uniform3(-1e3..1e3f64),
                (proptest::array::uniform3(-3.0..3.0f64), proptest::array::uniform3(-1.0..1.0f64)),
                proptest::prop_oneof![-4.0..4.0f64, -1e4..1e4f64, -1e15..1e15f64,
                                      proptest::strategy::Just(std::f64::consts::PI),
                                      proptest::strategy::Just(-std::f64::consts::PI)],
                (-1.0..1.0f64, 0.0..3.0f64, -1.0..1.0f64),
                (0.01..0.2f64, 0.1..3.0f64),
            ), RUNS),
            substeps in 1usize..12,
        ) {
            let mut alone = Vec::new();
            let mut states = Vec::new();
            let (mut cmds, mut mids, mut consts) = (Vec::new(), Vec::new(), Vec::new());
            // What earlier vehicles left in the sums, and what each substep's sums must become.
            let earlier: Vec<SubstepSums> = (0..substeps)
                .map(|s| SubstepSums {
                    pos: std::array::from_fn(|a| std::array::from_fn(|r| lanes[r].0[a] * 0.3 + s as f64)),
                    vel: std::array::from_fn(|a| std::array::from_fn(|r| lanes[r].1.0[a] - s as f64)),
                })
                .collect();
            let mut expected = earlier.clone();
            for (r, &(pos, (vel, wind), phi_r, (omega, v_cmd, vz_cmd), (h, tau))) in lanes.iter().enumerate() {
                let p = Params { h, tau, ..Params::default() };
                let c = StepConstants::new(&p);
                let cmd = Decision { omega, v_cmd, vz_cmd, ..Decision::default() };
                let s = VehicleState {
                    pos: Vector3::from(pos),
                    vel: Vector3::from(vel),
                    phi_r,
                    wind: Vector3::from(wind),
                };
                let mid = MidCourse::new(phi_r, omega, h);
                let (mut one, mut m) = (s, mid);
                for sum in expected.iter_mut() {
                    let ground = one.ground_velocity();
                    for a in 0..3 {
                        sum.pos[a][r] += one.pos[a];
                        sum.vel[a][r] += ground[a];
                    }
                    integrate_step_at(&mut one, &cmd, &m, &c);
                    m.advance();
                }
                alone.push(one);
                states.push(s);
                cmds.push(cmd);
                mids.push(mid);
                consts.push(c);
            }
            // The copy this CPU takes, then the portable one, each without sums and with them.
            let portable = |sums: Option<&mut [SubstepSums]>| {
                let mut states = states.clone();
                let [s0, s1, s2, s3] = &mut states[..] else { unreachable!() };
                let v = [s0, s1, s2, s3];
                let mut x = SubstepLanes::gather(
                    v.each_ref().map(|v| &**v),
                    std::array::from_fn(|r| &cmds[r]),
                    std::array::from_fn(|r| mids[r]),
                    std::array::from_fn(|r| &consts[r]),
                );
                x.substeps(substeps, sums);
                x.scatter(v);
                states
            };
            let this_cpu = |sums: Option<&mut [SubstepSums]>| {
                let mut states = states.clone();
                let [s0, s1, s2, s3] = &mut states[..] else { unreachable!() };
                substeps_side_by_side(
                    [s0, s1, s2, s3],
                    std::array::from_fn(|r| &cmds[r]),
                    std::array::from_fn(|r| &consts[r]),
                    substeps,
                    sums,
                );
                states
            };
            for run in [&portable as &dyn Fn(Option<&mut [SubstepSums]>) -> Vec<VehicleState>, &this_cpu] {
                proptest::prop_assert_eq!(format!("{:?}", run(None)), format!("{alone:?}"));
                let mut sums = earlier.clone();
                proptest::prop_assert_eq!(format!("{:?}", run(Some(&mut sums))), format!("{alone:?}"));
                proptest::prop_assert_eq!(format!("{sums:?}"), format!("{expected:?}"));
            }
        }
    }
}
