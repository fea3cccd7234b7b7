//! Altitude hold, vertical smoothing and course target (docs/model.md section 5, paper eqs. 19-20).

use crate::geometry::{tanh_with, wrap, Kinematics};
use crate::params::Params;

/// Altitude hold (paper eq. 19) with the \[fix\] restoring sign: `-g_perp tanh((z - z_alt) / a_z)`.
#[inline]
pub fn altitude_hold(i: &Kinematics, p: &Params) -> f64 {
    altitude_hold_at(i.pos.z, p, crate::exp::exp1)
}

/// [`altitude_hold`] at height `z`, with the given `exp` (for the lane loops of runs side by side).
#[inline(always)]
pub(crate) fn altitude_hold_at(z: f64, p: &Params, exp: impl Fn(f64) -> f64) -> f64 {
    -p.g_perp * tanh_with((z - p.z_alt) / p.a_z, exp)
}

/// Vertical smoothing with the \[fix\] damping sign: `-g_par sin(vz / max(|v|, 0.1))`.
#[inline]
pub fn vertical_smoothing(i: &Kinematics, p: &Params) -> f64 {
    -p.g_par * libm::sin(climb_angle(i))
}

/// The argument of the vertical smoothing's sine: `vz / max(|v|, 0.1)`.
#[inline(always)]
fn climb_angle(i: &Kinematics) -> f64 {
    climb_angle_at(i.vel.x, i.vel.y, i.vel.z)
}

/// [`climb_angle`] of the velocity `(vx, vy, vz)`, `|v|` as `nalgebra`'s norm takes it (its sum
/// of squares from zero, in that order), for the lane loops of runs side by side.
#[inline(always)]
pub(crate) fn climb_angle_at(vx: f64, vy: f64, vz: f64) -> f64 {
    vz / (0.0 + (vx * vx + vy * vy + vz * vz)).sqrt().max(0.1)
}

/// Course target (paper eq. 20, off by default): `g_nav sin(wrap(phi_target - phi_i))`.
#[inline]
pub fn course_target(i: &Kinematics, p: &Params) -> f64 {
    if p.g_nav == 0.0 {
        return 0.0;
    }
    p.g_nav * libm::sin(wrap(p.phi_target - i.course()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    #[test]
    fn test_altitude_hold_restores_towards_z_alt() {
        let p = Params::default();
        let high = Kinematics::new(
            0,
            Vector3::new(0.0, 0.0, 12.0),
            Vector3::new(1.0, 0.0, 0.0),
            0.0,
        );
        let low = Kinematics::new(
            0,
            Vector3::new(0.0, 0.0, 8.0),
            Vector3::new(1.0, 0.0, 0.0),
            0.0,
        );
        assert!(altitude_hold(&high, &p) < 0.0);
        assert!(altitude_hold(&low, &p) > 0.0);
    }

    #[test]
    fn test_vertical_smoothing_damps_climb() {
        let p = Params::default();
        let climbing = Kinematics::new(
            0,
            Vector3::new(0.0, 0.0, 10.0),
            Vector3::new(1.0, 0.0, 0.5),
            0.0,
        );
        assert!(vertical_smoothing(&climbing, &p) < 0.0);
    }

    #[test]
    fn test_course_target_turns_towards_target() {
        let p = Params {
            g_nav: 0.3,
            phi_target: 1.0,
            ..Params::default()
        };
        let i = Kinematics::new(0, Vector3::zeros(), Vector3::new(1.0, 0.0, 0.0), 0.0);
        assert!(course_target(&i, &p) > 0.0);
    }

    #[test]
    fn the_climb_angle_takes_the_speed_as_nalgebras_norm_does() {
        // A dense set of velocities, tiny, ordinary and huge, and the norm's own bits.
        let values: [f64; 12] = [
            0.0, -0.0, 1e-300, 3e-9, 0.07, 0.1, 0.3, 1.0, 1.7, -2.5, 1e8, 3e200,
        ];
        for &x in &values {
            for &y in &values {
                for &z in &values {
                    let v: Vector3<f64> = Vector3::new(x, y, -z);
                    let by_norm = v.z / v.norm().max(0.1);
                    assert_eq!(
                        climb_angle_at(x, y, -z).to_bits(),
                        by_norm.to_bits(),
                        "{v:?}"
                    );
                }
            }
        }
    }
}
