//! The four pairwise social terms of agent i reacting to neighbour j (MODEL.md section 2,
//! paper eqs. 13-16). Each is a pure function of the pair geometry and the parameters.

use crate::geometry::{tanh, PairGeometry};
use crate::params::{Params, Scales};

/// The four terms of one pair, and the influence they add up to (paper eq. 18).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairTerms {
    pub dphi_ali: f64,
    pub dphi_att: f64,
    pub dv: f64,
    pub dvz: f64,
}

/// Alignment (paper eq. 15), with the [fix] `d / d0_ali + 1` that makes `g_ali` dimensionless:
/// `g_ali (d/d0_ali + 1) exp(-(d/l_ali)^2) sin(dphi) (1 + a_ali cos(psi))`.
#[inline]
pub fn alignment(g: &PairGeometry, p: &Params, s: &Scales) -> f64 {
    let r = g.d * s.inv_l_ali;
    p.g_ali * (g.d * s.inv_d0_ali + 1.0) * (-r * r).exp() * g.sin_dphi * (1.0 + p.a_ali * g.cos_psi)
}

/// Attraction (paper eq. 16), repulsive below `d0_att`, with the [fix] `d / d0_att - 1`:
/// `g_att (d/d0_att - 1) / (1 + (d/l_att)^2) sin(psi) (1 - a_att cos(psi))`.
#[inline]
pub fn attraction(g: &PairGeometry, p: &Params, s: &Scales) -> f64 {
    let r = g.d * s.inv_l_att;
    p.g_att * (g.d * s.inv_d0_att - 1.0) / (1.0 + r * r) * g.sin_psi * (1.0 - p.a_att * g.cos_psi)
}

/// Speed (paper eq. 13) with the [fix] sign that speeds i up towards a far neighbour ahead:
/// `g_acc cos(psi) (d/d0_v - 1) / (1 + d/l_acc)`.
#[inline]
pub fn speed_term(g: &PairGeometry, p: &Params, s: &Scales) -> f64 {
    p.g_acc * g.cos_psi * (g.d * s.inv_d0_v - 1.0) / (1.0 + g.d * s.inv_l_acc)
}

/// Vertical (paper eq. 14) with the [fix] signed offset that keeps about `d0_z` of separation:
/// `g_z tanh((dz - s d0_z) / a_z) exp(-(d/l_z)^2)`, `s = +1` if `dz >= 0` else `-1`.
#[inline]
pub fn vertical_term(g: &PairGeometry, p: &Params, s: &Scales) -> f64 {
    let sign = if g.dz >= 0.0 { 1.0 } else { -1.0 };
    let r = g.d * s.inv_l_z;
    p.g_z * tanh((g.dz - sign * p.d0_z) * s.inv_a_z) * (-r * r).exp()
}

/// All four terms of one pair.
#[inline]
pub fn pair_terms(g: &PairGeometry, p: &Params, s: &Scales) -> PairTerms {
    PairTerms {
        dphi_ali: alignment(g, p, s),
        dphi_att: attraction(g, p, s),
        dv: speed_term(g, p, s),
        dvz: vertical_term(g, p, s),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{relative_geometry, Kinematics};
    use nalgebra::Vector3;

    fn at(x: f64, y: f64, z: f64, phi: f64) -> Kinematics {
        Kinematics::new(
            1,
            Vector3::new(x, y, z),
            Vector3::new(phi.cos(), phi.sin(), 0.0),
            phi,
        )
    }

    fn relative_geometry_p(
        i: &Kinematics,
        j: &Kinematics,
        p: &Params,
    ) -> crate::geometry::PairGeometry {
        relative_geometry(i, j, &Scales::of(p))
    }

    fn me() -> Kinematics {
        at(0.0, 0.0, 10.0, 0.0)
    }

    #[test]
    fn test_far_neighbour_ahead_left_attracts_and_speeds_up() {
        let p = Params::default();
        let g = relative_geometry_p(&me(), &at(8.0, 4.0, 10.0, 0.0), &p);
        let t = pair_terms(&g, &p, &Scales::of(&p));
        assert!(t.dphi_att > 0.0, "turns left: {}", t.dphi_att);
        assert!(t.dv > 0.0, "speeds up: {}", t.dv);
    }

    #[test]
    fn test_neighbour_closer_than_d0_att_on_the_left_repels() {
        let p = Params::default();
        let g = relative_geometry_p(&me(), &at(0.3, 1.5, 10.0, 0.0), &p);
        assert!(attraction(&g, &p, &Scales::of(&p)) < 0.0, "turns right");
    }

    #[test]
    fn test_vertical_term_descends_at_plus_one_and_climbs_at_plus_four() {
        let p = Params::default();
        let above1 = relative_geometry_p(&me(), &at(0.0, 0.0, 11.0, 0.0), &p);
        let above4 = relative_geometry_p(&me(), &at(0.0, 0.0, 14.0, 0.0), &p);
        assert!(vertical_term(&above1, &p, &Scales::of(&p)) < 0.0);
        assert!(vertical_term(&above4, &p, &Scales::of(&p)) > 0.0);
    }

    #[test]
    fn test_alignment_turns_towards_neighbour_course_more_when_ahead() {
        let p = Params::default();
        let ahead = relative_geometry_p(&me(), &at(2.0, 0.0, 10.0, 0.5), &p);
        let behind = relative_geometry_p(&me(), &at(-2.0, 0.0, 10.0, 0.5), &p);
        let (a, b) = (
            alignment(&ahead, &p, &Scales::of(&p)),
            alignment(&behind, &p, &Scales::of(&p)),
        );
        assert!(a > 0.0 && b > 0.0, "turns left: {a} {b}");
        assert!(a > b, "more when ahead: {a} vs {b}");
    }

    #[test]
    fn test_level_neighbour_does_not_push_down() {
        // The printed tanh((dz - d0_z)/a_z) would push every agent down; the [fix] is symmetric.
        let p = Params::default();
        let level = relative_geometry_p(&me(), &at(1.0, 0.0, 10.0, 0.0), &p);
        let below = relative_geometry_p(&me(), &at(1.0, 0.0, 9.0, 0.0), &p);
        let above = relative_geometry_p(&me(), &at(1.0, 0.0, 11.0, 0.0), &p);
        assert!(
            (vertical_term(&below, &p, &Scales::of(&p))
                + vertical_term(&above, &p, &Scales::of(&p)))
            .abs()
                < 1e-15
        );
        assert!(
            vertical_term(&level, &p, &Scales::of(&p)) < 0.0,
            "dz = 0 counts as above: s = +1"
        );
    }
}
