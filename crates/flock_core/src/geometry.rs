//! Relative geometry of a pair (docs/model.md section 1, paper eq. 17).
//!
//! Angles are carried as cosines and sines built from unit vectors rather than through `atan2`:
//! the terms only ever need `sin` and `cos` of the viewing angle and of the heading difference,
//! and dot/cross products give them without transcendental calls in the hot loop.

use nalgebra::Vector3;

use crate::params::Scales;

/// Below this horizontal speed the course is undefined and the course reference is used instead.
pub const V_COURSE_MIN: f64 = 0.05;

/// `sqrt(x^2 + y^2)`. Not `f64::hypot`: libm's hypot guards against overflow at 1e154 m at five
/// times the cost, and it sits in the innermost loop.
#[inline]
pub fn norm2(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

/// `tanh(x)` from one `exp` (the engine's, [`crate::exp::exp1`]), cheaper than `libm::tanh`,
/// which goes through `expm1`. It is within 2.3e-16 absolutely of the C library's `tanh` (two ulps near
/// +-1; test `one_exp_tanh_matches_libm`); the relative error grows only for |x| < 1e-8, where
/// the value itself is below 1e-8.
#[inline]
pub fn tanh(x: f64) -> f64 {
    tanh_with(x, crate::exp::exp1)
}

/// [`tanh`] with the given `exp`.
#[inline(always)]
pub(crate) fn tanh_with(x: f64, exp: impl Fn(f64) -> f64) -> f64 {
    let e = exp(-2.0 * x.abs());
    ((1.0 - e) / (1.0 + e)).copysign(x)
}

/// `wrap(a)`: the angle in [-pi, pi), `(a + pi).rem_euclid(2 pi) - pi`.
///
/// Within a turn of [0, 2 pi) the remainder is taken by one subtraction or addition, which gives
/// `rem_euclid`'s bits (the library's `fmod` is exact, and so is `b - 2 pi` for b in
/// [2 pi, 4 pi) by Sterbenz's lemma; for b in [-2 pi, 0) `rem_euclid` itself adds 2 pi); only
/// farther angles pay for `fmod`.
#[inline]
pub fn wrap(a: f64) -> f64 {
    use std::f64::consts::{PI, TAU};
    let b = a + PI;
    let r = if (0.0..TAU).contains(&b) {
        b
    } else if (TAU..2.0 * TAU).contains(&b) {
        b - TAU
    } else if (-TAU..0.0).contains(&b) {
        b + TAU
    } else {
        b.rem_euclid(TAU)
    };
    r - PI
}

/// What one agent looks like to the model: position, velocity, course reference, and the course
/// derived from them, as a unit vector `(cos phi, sin phi)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kinematics {
    pub id: u32,
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub phi_r: f64,
    /// Horizontal speed `V`.
    pub speed: f64,
    pub cos_phi: f64,
    pub sin_phi: f64,
}

impl Kinematics {
    /// Course `phi = atan2(vy, vx)`, or the course reference `phi_r` when `V < 0.05`.
    pub fn new(id: u32, pos: Vector3<f64>, vel: Vector3<f64>, phi_r: f64) -> Self {
        let speed = norm2(vel.x, vel.y);
        let (cos_phi, sin_phi) = if speed >= V_COURSE_MIN {
            (vel.x / speed, vel.y / speed)
        } else {
            let (s, c) = libm::sincos(phi_r);
            (c, s)
        };
        Kinematics {
            id,
            pos,
            vel,
            phi_r,
            speed,
            cos_phi,
            sin_phi,
        }
    }

    /// The course angle itself.
    pub fn course(&self) -> f64 {
        libm::atan2(self.sin_phi, self.cos_phi)
    }
}

/// Where j is as seen by i (docs/model.md section 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairGeometry {
    /// `d_ij^c`, the distance with the vertical axis down-weighted by `sigma_z`.
    pub d: f64,
    pub cos_psi: f64,
    pub sin_psi: f64,
    /// `sin(dphi)`, `dphi = wrap(phi_j - phi_i)`.
    pub sin_dphi: f64,
    /// `d_ij^z = z_j - z_i`.
    pub dz: f64,
}

/// The unit vector of the horizontal bearing from `from` to `to`.
/// Coincident points get the bearing (1, 0), which is `atan2(0, 0) = 0`.
#[inline]
pub fn horizontal_bearing(from: &Vector3<f64>, to: &Vector3<f64>) -> (f64, f64) {
    let dx = to.x - from.x;
    let dy = to.y - from.y;
    let rho = norm2(dx, dy);
    if rho > 0.0 {
        let inv = 1.0 / rho;
        (dx * inv, dy * inv)
    } else {
        (1.0, 0.0)
    }
}

/// `cos` and `sin` of the viewing angle `psi` for a horizontal bearing `(bx, by)` from `i`.
#[inline]
pub fn viewing_angle_of_bearing(i: &Kinematics, bx: f64, by: f64) -> (f64, f64) {
    (
        bx * i.cos_phi + by * i.sin_phi,
        by * i.cos_phi - bx * i.sin_phi,
    )
}

/// `cos` and `sin` of the viewing angle `psi = wrap(atan2(dy, dx) - phi_i)` of point `to` from `i`.
#[inline]
pub fn viewing_angle(i: &Kinematics, to: &Vector3<f64>) -> (f64, f64) {
    let (bx, by) = horizontal_bearing(&i.pos, to);
    viewing_angle_of_bearing(i, bx, by)
}

/// `d_ij^c = sqrt(dx^2 + dy^2 + (dz / sigma_z)^2)` (paper eq. 17).
#[inline]
pub fn weighted_distance(from: &Vector3<f64>, to: &Vector3<f64>, sigma_z: f64) -> f64 {
    let dx = to.x - from.x;
    let dy = to.y - from.y;
    let dzw = (to.z - from.z) / sigma_z;
    (dx * dx + dy * dy + dzw * dzw).sqrt()
}

/// What a pair shares whichever of the two looks: the distance, and the bearing and height
/// difference up to their sign. Computing it once serves both (i, j) and (j, i), bit for bit:
/// negating a difference is exact in floating point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Separation {
    /// Unit horizontal bearing from i to j; (1, 0) when they are horizontally coincident.
    pub bx: f64,
    pub by: f64,
    pub coincident: bool,
    /// `d_ij^c`.
    pub d: f64,
    /// `z_j - z_i`.
    pub dz: f64,
}

impl Separation {
    /// The separation of j from i.
    #[inline]
    pub fn between(i: &Vector3<f64>, j: &Vector3<f64>, s: &Scales) -> Self {
        let (dx, dy, dz) = (j.x - i.x, j.y - i.y, j.z - i.z);
        let dzw = dz * s.inv_sigma_z;
        let rho = norm2(dx, dy);
        let (bx, by, coincident) = if rho > 0.0 {
            let inv = 1.0 / rho;
            (dx * inv, dy * inv, false)
        } else {
            (1.0, 0.0, true)
        };
        Separation {
            bx,
            by,
            coincident,
            d: (dx * dx + dy * dy + dzw * dzw).sqrt(),
            dz,
        }
    }

    /// The separation of i from j: equal, bit for bit, to `between(j, i)`.
    #[inline]
    pub fn reversed(&self) -> Self {
        let (bx, by) = if self.coincident {
            (1.0, 0.0)
        } else {
            (-self.bx, -self.by)
        };
        Separation {
            bx,
            by,
            coincident: self.coincident,
            d: self.d,
            dz: -self.dz,
        }
    }

    /// The geometry of j as seen by i, given their separation.
    #[inline]
    pub fn seen_by(&self, i: &Kinematics, j: &Kinematics) -> PairGeometry {
        let (cos_psi, sin_psi) = viewing_angle_of_bearing(i, self.bx, self.by);
        PairGeometry {
            d: self.d,
            cos_psi,
            sin_psi,
            sin_dphi: j.sin_phi * i.cos_phi - j.cos_phi * i.sin_phi,
            dz: self.dz,
        }
    }
}

/// The geometry of j relative to i.
#[inline]
pub fn relative_geometry(i: &Kinematics, j: &Kinematics, s: &Scales) -> PairGeometry {
    Separation::between(&i.pos, &j.pos, s).seen_by(i, j)
}

/// A vehicle of id `id` at `(x, y, z)` flying level at speed `v` along course `phi`: the tests'
/// agent, its velocity from the C library's cosine and sine (independent of the engine's).
#[cfg(test)]
#[allow(clippy::disallowed_methods)]
pub(crate) fn flying(id: u32, x: f64, y: f64, z: f64, phi: f64, v: f64) -> Kinematics {
    Kinematics::new(
        id,
        Vector3::new(x, y, z),
        Vector3::new(v * phi.cos(), v * phi.sin(), 0.0),
        phi,
    )
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    #[test]
    fn wrap_gives_rem_euclids_bits() {
        use std::f64::consts::{PI, TAU};
        let slow = |a: f64| (a + PI).rem_euclid(TAU) - PI;
        let mut state = 0x2545_F491_4F6C_DD1Du64;
        let mut cases = vec![
            0.0,
            -0.0,
            PI,
            -PI,
            TAU,
            -TAU,
            3.0 * PI,
            -3.0 * PI,
            2.0 * TAU,
            -2.0 * TAU,
            1e-300,
            -1e-300,
            1e300,
            -1e300,
            f64::NAN,
            f64::INFINITY,
            f64::NEG_INFINITY,
        ];
        for _ in 0..200_000 {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            let u = (state >> 11) as f64 / (1u64 << 53) as f64;
            cases.push((u - 0.5) * 8.0 * TAU);
            cases.push((u - 0.5) * 1e-12 + PI);
            cases.push((u - 0.5) * 1e-12 - PI);
        }
        for a in cases {
            let (fast, reference) = (wrap(a), slow(a));
            assert!(
                fast.to_bits() == reference.to_bits() || (fast.is_nan() && reference.is_nan()),
                "{a:e}: {fast:e} vs {reference:e}"
            );
        }
    }

    use super::*;

    fn agent(x: f64, y: f64, z: f64, phi: f64) -> Kinematics {
        flying(0, x, y, z, phi, 1.0)
    }

    #[test]
    fn angles_equal_their_atan2_definitions() {
        let p = Scales::of(&crate::params::Params::default());
        for (xi, yi, phii, xj, yj, phij) in [
            (0.0, 0.0, 0.3, 2.0, 1.0, -2.9),
            (1.0, -4.0, 3.1, -2.0, 7.0, 0.5),
            (5.0, 5.0, -1.2, 5.0, 5.0, 2.0),
        ] {
            let i = agent(xi, yi, 10.0, phii);
            let j = agent(xj, yj, 11.0, phij);
            let g = relative_geometry(&i, &j, &p);
            let psi = wrap((yj - yi).atan2(xj - xi) - phii);
            let dphi = wrap(phij - phii);
            assert!((g.cos_psi - psi.cos()).abs() < 1e-12);
            assert!((g.sin_psi - psi.sin()).abs() < 1e-12);
            assert!((g.sin_dphi - dphi.sin()).abs() < 1e-12);
        }
    }

    #[test]
    fn reversed_separation_is_the_other_way_round_bit_for_bit() {
        let s = Scales::of(&crate::params::Params::default());
        for (a, b) in [
            (Vector3::new(0.3, -1.7, 10.1), Vector3::new(2.9, 4.4, 8.7)),
            (Vector3::new(1.0, 1.0, 10.0), Vector3::new(1.0, 1.0, 12.0)),
            (Vector3::new(1.0, 1.0, 10.0), Vector3::new(1.0, 1.0, 10.0)),
        ] {
            assert_eq!(
                Separation::between(&a, &b, &s).reversed(),
                Separation::between(&b, &a, &s)
            );
        }
    }

    #[test]
    fn slow_agents_use_their_course_reference() {
        let k = Kinematics::new(0, Vector3::zeros(), Vector3::new(0.01, 0.0, 0.0), 1.0);
        assert!((k.course() - 1.0).abs() < 1e-12);
    }

    #[test]
    fn one_exp_tanh_matches_libm() {
        for i in -4000..=4000 {
            let x = i as f64 * 0.005 + 1e-3;
            assert!((tanh(x) - x.tanh()).abs() < 2.3e-16, "{x}");
        }
        assert_eq!(tanh(0.0), 0.0);
        assert_eq!(tanh(1e300), 1.0);
        assert_eq!(tanh(-1e300), -1.0);
    }

    #[test]
    fn wrap_lands_in_half_open_interval() {
        use std::f64::consts::PI;
        assert_eq!(wrap(PI), -PI);
        assert!((wrap(3.0 * PI + 0.1) - (-PI + 0.1)).abs() < 1e-12);
        assert!((wrap(-0.2) + 0.2).abs() < 1e-15);
    }
}
