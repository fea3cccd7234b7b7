//! The four pairwise social terms of agent i reacting to neighbour j (docs/model.md section 2,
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

/// The distance profiles of the four terms: every factor that depends on the pair only through
/// `d` and `dz`. They hold all of the terms' exponentials and divisions, and they are the same for
/// (i, j) and (j, i) up to the sign of the vertical one, so a swarm computes them once per pair.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Profiles {
    pub alignment: f64,
    pub attraction: f64,
    pub speed: f64,
    pub vertical: f64,
}

/// `(d/d0_ali + 1) exp(-(d/l_ali)^2)`, with the \[fix\] `d / d0_ali + 1` that makes `g_ali`
/// dimensionless.
#[inline]
pub fn alignment_profile(d: f64, s: &Scales) -> f64 {
    let r = d * s.inv_l_ali;
    (d * s.inv_d0_ali + 1.0) * libm::exp(-r * r)
}

/// `(d/d0_att - 1) / (1 + (d/l_att)^2)`, with the \[fix\] `d / d0_att - 1`: repulsive below `d0_att`.
#[inline]
pub fn attraction_profile(d: f64, s: &Scales) -> f64 {
    let r = d * s.inv_l_att;
    (d * s.inv_d0_att - 1.0) / (1.0 + r * r)
}

/// `(d/d0_v - 1) / (1 + d/l_acc)`, with the \[fix\] sign that speeds i up towards a far neighbour.
#[inline]
pub fn speed_profile(d: f64, s: &Scales) -> f64 {
    (d * s.inv_d0_v - 1.0) / (1.0 + d * s.inv_l_acc)
}

/// `tanh((dz - s d0_z) / a_z) exp(-(d/l_z)^2)`, `s = +1` if `dz >= 0` else `-1`: the \[fix\] signed
/// offset that keeps about `d0_z` of vertical separation.
#[inline]
pub fn vertical_profile(d: f64, dz: f64, p: &Params, s: &Scales) -> f64 {
    let sign = if dz >= 0.0 { 1.0 } else { -1.0 };
    let r = d * s.inv_l_z;
    tanh((dz - sign * p.d0_z) * s.inv_a_z) * libm::exp(-r * r)
}

impl Profiles {
    #[inline]
    pub fn of(d: f64, dz: f64, p: &Params, s: &Scales) -> Self {
        Profiles {
            alignment: alignment_profile(d, s),
            attraction: attraction_profile(d, s),
            speed: speed_profile(d, s),
            vertical: vertical_profile(d, dz, p, s),
        }
    }

    /// The profiles of the reversed pair: `Profiles::of(d, -dz)`, bit for bit. The vertical one
    /// is odd in dz (tanh is computed odd exactly), except that dz = 0 counts as above both ways.
    #[inline]
    pub fn reversed(&self, dz: f64) -> Self {
        Profiles {
            vertical: if dz == 0.0 {
                self.vertical
            } else {
                -self.vertical
            },
            ..*self
        }
    }
}

/// Alignment (paper eq. 15): `g_ali (d/d0_ali + 1) exp(-(d/l_ali)^2) sin(dphi) (1 + a_ali cos(psi))`.
#[inline]
pub fn alignment(g: &PairGeometry, f: &Profiles, p: &Params) -> f64 {
    p.g_ali * f.alignment * g.sin_dphi * (1.0 + p.a_ali * g.cos_psi)
}

/// Attraction (paper eq. 16): `g_att (d/d0_att - 1) / (1 + (d/l_att)^2) sin(psi) (1 - a_att cos(psi))`.
#[inline]
pub fn attraction(g: &PairGeometry, f: &Profiles, p: &Params) -> f64 {
    p.g_att * f.attraction * g.sin_psi * (1.0 - p.a_att * g.cos_psi)
}

/// Speed (paper eq. 13): `g_acc cos(psi) (d/d0_v - 1) / (1 + d/l_acc)`.
#[inline]
pub fn speed_term(g: &PairGeometry, f: &Profiles, p: &Params) -> f64 {
    p.g_acc * g.cos_psi * f.speed
}

/// Vertical (paper eq. 14): `g_z tanh((dz - s d0_z) / a_z) exp(-(d/l_z)^2)`.
#[inline]
pub fn vertical_term(f: &Profiles, p: &Params) -> f64 {
    p.g_z * f.vertical
}

/// All four terms of one pair, given its profiles.
#[inline]
pub fn terms_with(g: &PairGeometry, f: &Profiles, p: &Params) -> PairTerms {
    PairTerms {
        dphi_ali: alignment(g, f, p),
        dphi_att: attraction(g, f, p),
        dv: speed_term(g, f, p),
        dvz: vertical_term(f, p),
    }
}

/// All four terms of one pair.
#[inline]
pub fn pair_terms(g: &PairGeometry, p: &Params, s: &Scales) -> PairTerms {
    terms_with(g, &Profiles::of(g.d, g.dz, p, s), p)
}

#[cfg(test)]
// The tests compare with the C library's functions: an independent implementation.
#[allow(clippy::disallowed_methods)]
mod tests {
    use super::*;
    use crate::geometry::{relative_geometry, Kinematics};

    fn at(x: f64, y: f64, z: f64, phi: f64) -> Kinematics {
        crate::geometry::flying(1, x, y, z, phi, 1.0)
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
        assert!(
            pair_terms(&g, &p, &Scales::of(&p)).dphi_att < 0.0,
            "turns right"
        );
    }

    #[test]
    fn test_vertical_term_descends_at_plus_one_and_climbs_at_plus_four() {
        let p = Params::default();
        let above1 = relative_geometry_p(&me(), &at(0.0, 0.0, 11.0, 0.0), &p);
        let above4 = relative_geometry_p(&me(), &at(0.0, 0.0, 14.0, 0.0), &p);
        assert!(pair_terms(&above1, &p, &Scales::of(&p)).dvz < 0.0);
        assert!(pair_terms(&above4, &p, &Scales::of(&p)).dvz > 0.0);
    }

    #[test]
    fn test_alignment_turns_towards_neighbour_course_more_when_ahead() {
        let p = Params::default();
        let ahead = relative_geometry_p(&me(), &at(2.0, 0.0, 10.0, 0.5), &p);
        let behind = relative_geometry_p(&me(), &at(-2.0, 0.0, 10.0, 0.5), &p);
        let (a, b) = (
            pair_terms(&ahead, &p, &Scales::of(&p)).dphi_ali,
            pair_terms(&behind, &p, &Scales::of(&p)).dphi_ali,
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
            (pair_terms(&below, &p, &Scales::of(&p)).dvz
                + pair_terms(&above, &p, &Scales::of(&p)).dvz)
                .abs()
                < 1e-15
        );
        assert!(
            pair_terms(&level, &p, &Scales::of(&p)).dvz < 0.0,
            "dz = 0 counts as above: s = +1"
        );
    }
}
