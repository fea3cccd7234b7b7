//! The arena: circular wall, floor and ceiling (docs/model.md section 4).
//!
//! The wall turns agents back towards the inside and attenuates their social course terms near it;
//! floor and ceiling push vertically with logistic profiles. With `arena = false` none of these act
//! (the authors' phase-diagram runs were in unbounded space).

use crate::exp::exp1;
use crate::geometry::{norm2, Kinematics};
use crate::params::Params;

/// Distance to the wall, `max(0, R_a - rho)`: 0 outside the arena \[fix\], so an agent that got out
/// is turned back at full strength instead of seeing a growing distance.
#[inline]
pub fn wall_distance(i: &Kinematics, p: &Params) -> f64 {
    (p.r_a - norm2(i.pos.x, i.pos.y)).max(0.0)
}

/// Course term of the wall:
/// `g_w sin(theta_w) (1 + e_w1 cos(theta_w) + e_w2 cos(2 theta_w)) exp(-(r_w / l_w)^2)`,
/// `theta_w = wrap(phi_i - atan2(y_i, x_i))` the course relative to the outward normal.
#[inline]
pub fn wall_course(i: &Kinematics, p: &Params) -> f64 {
    wall_terms(i, p).1
}

/// Attenuation of the social course terms near the wall, `A_w = 1 - exp(-(r_w / l_w)^2)`.
#[inline]
pub fn wall_attenuation(i: &Kinematics, p: &Params) -> f64 {
    wall_terms(i, p).0
}

/// `(wall_attenuation, wall_course)` together, the wall's Gaussian `exp(-(r_w / l_w)^2)`
/// computed once for both (the decision needs both).
#[inline]
pub fn wall_terms(i: &Kinematics, p: &Params) -> (f64, f64) {
    if !p.arena {
        return (1.0, 0.0);
    }
    wall_terms_at(i.pos.x, i.pos.y, i.cos_phi, i.sin_phi, p, exp1)
}

/// [`wall_terms`] inside the arena for an agent at `(x, y)` on course `(cos phi, sin phi)`, with
/// the given `exp` (the lane loops of runs side by side pass `exp::exp` itself, which is what
/// [`exp1`] runs).
#[inline(always)]
pub(crate) fn wall_terms_at(
    x: f64,
    y: f64,
    cos_phi: f64,
    sin_phi: f64,
    p: &Params,
    exp: impl Fn(f64) -> f64,
) -> (f64, f64) {
    let rho = norm2(x, y);
    let (nx, ny) = if rho > 0.0 {
        (x / rho, y / rho)
    } else {
        (1.0, 0.0)
    };
    let cos_t = cos_phi * nx + sin_phi * ny;
    let sin_t = sin_phi * nx - cos_phi * ny;
    let cos_2t = 2.0 * cos_t * cos_t - 1.0;
    // `wall_distance`, with the rho already at hand.
    let r = (p.r_a - rho).max(0.0) / p.l_w;
    let g = exp(-r * r);
    (
        1.0 - g,
        p.g_w * sin_t * (1.0 + p.e_w1 * cos_t + p.e_w2 * cos_2t) * g,
    )
}

/// Floor and ceiling: `2 g_zw / (1 + exp((z - z_min - dz_w)/dz_w)) - 2 g_zw / (1 + exp((z_max - z - dz_w)/dz_w))`.
#[inline]
pub fn floor_ceiling(i: &Kinematics, p: &Params) -> f64 {
    if !p.arena {
        return 0.0;
    }
    floor_ceiling_at(i.pos.z, p, exp1)
}

/// [`floor_ceiling`] inside the arena at height `z`, with the given `exp`.
#[inline(always)]
pub(crate) fn floor_ceiling_at(z: f64, p: &Params, exp: impl Fn(f64) -> f64) -> f64 {
    let up = 2.0 * p.g_zw / (1.0 + exp((z - p.z_min - p.dz_w) / p.dz_w));
    let down = 2.0 * p.g_zw / (1.0 + exp((p.z_max - z - p.dz_w) / p.dz_w));
    up - down
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;

    fn at(x: f64, y: f64, z: f64, phi: f64) -> Kinematics {
        crate::geometry::flying(0, x, y, z, phi, 1.0)
    }

    #[test]
    fn test_wall_one_metre_away_turns_towards_inside_strongly() {
        let p = Params::default();
        // On the +x axis, 1 m from the wall; the outward normal is +x; course 30 deg to its left.
        let theta = 30f64.to_radians();
        let i = at(p.r_a - 1.0, 0.0, 10.0, theta);
        let w = wall_course(&i, &p);
        assert!(w > 0.5, "turns further from the normal at {w} rad/s");
        let j = at(p.r_a - 1.0, 0.0, 10.0, -theta);
        assert!(
            wall_course(&j, &p) < -0.5,
            "mirror image turns the other way"
        );
    }

    #[test]
    fn test_wall_term_vanishes_at_centre_of_arena() {
        let p = Params::default();
        for phi in [0.0, 1.0, -2.5, 3.0] {
            assert!(wall_course(&at(0.0, 0.0, 10.0, phi), &p).abs() < 1e-6);
        }
        assert!((wall_attenuation(&at(0.0, 0.0, 10.0, 0.0), &p) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn test_outside_the_arena_the_wall_acts_at_full_strength() {
        let p = Params::default();
        let theta = 30f64.to_radians();
        let on = wall_course(&at(p.r_a, 0.0, 10.0, theta), &p);
        let out = wall_course(&at(p.r_a + 10.0, 0.0, 10.0, theta), &p);
        assert_eq!(on, out);
        assert_eq!(wall_attenuation(&at(p.r_a + 10.0, 0.0, 10.0, 0.0), &p), 0.0);
    }

    #[test]
    fn test_floor_pushes_up_and_ceiling_pushes_down() {
        let p = Params::default();
        assert!(floor_ceiling(&at(0.0, 0.0, p.z_min, 0.0), &p) > 0.5 * p.g_zw);
        assert!(floor_ceiling(&at(0.0, 0.0, p.z_max, 0.0), &p) < -0.5 * p.g_zw);
        assert!(floor_ceiling(&at(0.0, 0.0, 10.0, 0.0), &p).abs() < 0.1 * p.g_zw);
    }

    #[test]
    fn test_arena_off_means_no_wall_terms() {
        let p = Params {
            arena: false,
            ..Params::default()
        };
        let i = at(p.r_a - 1.0, 0.0, p.z_min, 0.3);
        assert_eq!(wall_course(&i, &p), 0.0);
        assert_eq!(wall_attenuation(&i, &p), 1.0);
        assert_eq!(floor_ceiling(&i, &p), 0.0);
    }
}
