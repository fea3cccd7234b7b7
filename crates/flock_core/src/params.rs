//! The model's parameters, named as in docs/model.md section 8 (preset `paper-sim` is the default).
//!
//! One struct, like rapier's `IntegrationParameters`: every term of the model reads its constants
//! from here, so the code and the specification use the same names. Python validates user input
//! with ranges and messages; [`Params::check`] is the engine's own guard against values that would
//! make the integration meaningless (it never trusts its caller).

use serde::{Deserialize, Serialize};

/// How messages on a link are lost (docs/model.md section 6).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum LossModel {
    /// Nothing is lost.
    #[default]
    None,
    /// Each message is lost with probability `p_loss`.
    Bernoulli,
    /// A two-state Gilbert-Elliott chain: good -> bad with `p_gb`, bad -> good with `p_bg`,
    /// messages lost with `p_bad` in the bad state (never in the good one).
    GilbertElliott,
}

/// All model parameters. Field names are docs/model.md symbols in snake_case.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Params {
    // alignment (paper eq. 15)
    pub g_ali: f64,
    pub a_ali: f64,
    pub d0_ali: f64,
    pub l_ali: f64,
    // attraction (paper eq. 16)
    pub g_att: f64,
    pub a_att: f64,
    pub d0_att: f64,
    pub l_att: f64,
    // speed (paper eq. 13)
    pub g_acc: f64,
    pub d0_v: f64,
    pub l_acc: f64,
    pub v0: f64,
    pub v_min: f64,
    pub v_max: f64,
    // vertical (paper eqs. 14, 17)
    pub g_z: f64,
    pub d0_z: f64,
    pub a_z: f64,
    pub l_z: f64,
    pub sigma_z: f64,
    pub vz_max: f64,
    // arena: wall, floor, ceiling
    pub arena: bool,
    pub r_a: f64,
    pub g_w: f64,
    pub l_w: f64,
    pub e_w1: f64,
    pub e_w2: f64,
    pub z_min: f64,
    pub z_max: f64,
    pub g_zw: f64,
    pub dz_w: f64,
    // navigation (paper eqs. 19, 20)
    pub z_alt: f64,
    pub g_perp: f64,
    pub g_par: f64,
    pub g_nav: f64,
    pub phi_target: f64,
    // reaction to intruders
    pub g_rep: f64,
    pub l_rep: f64,
    pub g_zi: f64,
    // intruder path
    pub v_i: f64,
    pub z_i: f64,
    pub r_i: f64,
    pub d_lock: f64,
    pub t_pause: f64,
    // neighbours
    pub k: usize,
    // rates and vehicle
    pub dt_c: f64,
    pub h: f64,
    pub tau: f64,
    pub omega_max: f64,
    // noise and disturbances
    pub n_phi: f64,
    pub n_v: f64,
    pub n_z: f64,
    pub sigma_gps: f64,
    pub sigma_wind: f64,
    pub tau_wind: f64,
    // communication
    pub t_share: f64,
    pub t_forget: f64,
    pub dead_reckoning: bool,
    pub l0: f64,
    pub jitter: f64,
    pub loss_model: LossModel,
    pub p_loss: f64,
    pub p_gb: f64,
    pub p_bg: f64,
    pub p_bad: f64,
    /// Horizontal communication range; `None` is unlimited.
    pub r_comm: Option<f64>,
    // metrics and initial conditions
    pub t_skip: f64,
    pub d_col: f64,
    pub r_init: f64,
}

impl Default for Params {
    /// Preset `paper-sim` (docs/model.md section 8).
    fn default() -> Self {
        Params {
            g_ali: 0.2,
            a_ali: 0.6,
            d0_ali: 2.0,
            l_ali: 3.0,
            g_att: 0.5,
            a_att: -0.33,
            d0_att: 3.0,
            l_att: 5.0,
            g_acc: 0.3,
            d0_v: 3.5,
            l_acc: 2.5,
            v0: 1.0,
            v_min: 0.2,
            v_max: 2.0,
            g_z: 0.2,
            d0_z: 2.0,
            a_z: 1.0,
            l_z: 5.0,
            sigma_z: 2.0,
            vz_max: 1.0,
            arena: true,
            r_a: 25.0,
            g_w: 1.5,
            l_w: 2.5,
            e_w1: 1.0,
            e_w2: 0.25,
            z_min: 5.0,
            z_max: 15.0,
            g_zw: 0.5,
            dz_w: 1.0,
            z_alt: 10.0,
            g_perp: 0.5,
            g_par: 0.1,
            g_nav: 0.0,
            phi_target: 0.0,
            g_rep: 1.2,
            l_rep: 4.0,
            g_zi: 1.0,
            v_i: 2.0,
            z_i: 10.0,
            r_i: 30.0,
            d_lock: 10.0,
            t_pause: 30.0,
            k: 2,
            dt_c: 0.5,
            h: 0.05,
            tau: 1.119,
            omega_max: 2.0,
            n_phi: 0.0035,
            n_v: 0.01,
            n_z: 0.05,
            sigma_gps: 0.0,
            sigma_wind: 0.0,
            tau_wind: 2.0,
            t_share: 0.5,
            t_forget: 5.0,
            dead_reckoning: false,
            l0: 0.0,
            jitter: 0.0,
            loss_model: LossModel::None,
            p_loss: 0.0,
            p_gb: 0.05,
            p_bg: 0.5,
            p_bad: 0.5,
            r_comm: None,
            t_skip: 60.0,
            d_col: 0.5,
            r_init: 5.0,
        }
    }
}

/// Reciprocals of the length scales of the pair terms, computed once per decision so that the
/// pair loop multiplies instead of dividing (a division costs several multiplications, and there
/// were a dozen per pair).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Scales {
    pub inv_d0_ali: f64,
    pub inv_l_ali: f64,
    pub inv_d0_att: f64,
    pub inv_l_att: f64,
    pub inv_d0_v: f64,
    pub inv_l_acc: f64,
    pub inv_a_z: f64,
    pub inv_l_z: f64,
    pub inv_sigma_z: f64,
}

impl Scales {
    pub fn of(p: &Params) -> Self {
        Scales {
            inv_d0_ali: 1.0 / p.d0_ali,
            inv_l_ali: 1.0 / p.l_ali,
            inv_d0_att: 1.0 / p.d0_att,
            inv_l_att: 1.0 / p.l_att,
            inv_d0_v: 1.0 / p.d0_v,
            inv_l_acc: 1.0 / p.l_acc,
            inv_a_z: 1.0 / p.a_z,
            inv_l_z: 1.0 / p.l_z,
            inv_sigma_z: 1.0 / p.sigma_z,
        }
    }
}

/// A parameter that the engine refuses, with the reason.
#[derive(Clone, Debug, PartialEq)]
pub struct ParamError(pub String);

impl std::fmt::Display for ParamError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for ParamError {}

impl Params {
    /// Parse a JSON object; missing fields take their defaults, unknown fields are refused.
    pub fn from_json(text: &str) -> Result<Self, ParamError> {
        let p: Params =
            serde_json::from_str(text).map_err(|e| ParamError(format!("params: {e}")))?;
        p.check()?;
        Ok(p)
    }

    /// The whole parameter set as a JSON object.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("params serialise")
    }

    /// Physics steps per control tick; `dt_c` must be an integer multiple of `h`.
    pub fn substeps(&self) -> usize {
        (self.dt_c / self.h).round() as usize
    }

    /// Control ticks per state broadcast; `t_share` must be an integer multiple of `dt_c`.
    pub fn share_every(&self) -> u64 {
        ((self.t_share / self.dt_c).round() as u64).max(1)
    }

    /// Refuse what would make the engine meaningless (non-finite values, non-positive scales,
    /// incommensurate rates). Ranges for users live in the Python scenario layer.
    pub fn check(&self) -> Result<(), ParamError> {
        let named: [(&str, f64); 65] = [
            ("g_ali", self.g_ali),
            ("a_ali", self.a_ali),
            ("d0_ali", self.d0_ali),
            ("l_ali", self.l_ali),
            ("g_att", self.g_att),
            ("a_att", self.a_att),
            ("d0_att", self.d0_att),
            ("l_att", self.l_att),
            ("g_acc", self.g_acc),
            ("d0_v", self.d0_v),
            ("l_acc", self.l_acc),
            ("v0", self.v0),
            ("v_min", self.v_min),
            ("v_max", self.v_max),
            ("g_z", self.g_z),
            ("d0_z", self.d0_z),
            ("a_z", self.a_z),
            ("l_z", self.l_z),
            ("sigma_z", self.sigma_z),
            ("vz_max", self.vz_max),
            ("r_a", self.r_a),
            ("g_w", self.g_w),
            ("l_w", self.l_w),
            ("e_w1", self.e_w1),
            ("e_w2", self.e_w2),
            ("z_min", self.z_min),
            ("z_max", self.z_max),
            ("g_zw", self.g_zw),
            ("dz_w", self.dz_w),
            ("z_alt", self.z_alt),
            ("g_perp", self.g_perp),
            ("g_par", self.g_par),
            ("g_nav", self.g_nav),
            ("phi_target", self.phi_target),
            ("g_rep", self.g_rep),
            ("l_rep", self.l_rep),
            ("g_zi", self.g_zi),
            ("v_i", self.v_i),
            ("z_i", self.z_i),
            ("r_i", self.r_i),
            ("d_lock", self.d_lock),
            ("t_pause", self.t_pause),
            ("dt_c", self.dt_c),
            ("h", self.h),
            ("tau", self.tau),
            ("omega_max", self.omega_max),
            ("n_phi", self.n_phi),
            ("n_v", self.n_v),
            ("n_z", self.n_z),
            ("sigma_gps", self.sigma_gps),
            ("sigma_wind", self.sigma_wind),
            ("tau_wind", self.tau_wind),
            ("t_share", self.t_share),
            ("t_forget", self.t_forget),
            ("l0", self.l0),
            ("jitter", self.jitter),
            ("p_loss", self.p_loss),
            ("p_gb", self.p_gb),
            ("p_bg", self.p_bg),
            ("p_bad", self.p_bad),
            ("r_comm", self.r_comm.unwrap_or(1.0)),
            ("t_skip", self.t_skip),
            ("d_col", self.d_col),
            ("r_init", self.r_init),
            ("k", self.k as f64),
        ];
        for (name, v) in named {
            if !v.is_finite() {
                return Err(ParamError(format!("{name} = {v} must be finite")));
            }
        }
        let positive = [
            ("d0_ali", self.d0_ali),
            ("l_ali", self.l_ali),
            ("d0_att", self.d0_att),
            ("l_att", self.l_att),
            ("d0_v", self.d0_v),
            ("l_acc", self.l_acc),
            ("a_z", self.a_z),
            ("l_z", self.l_z),
            ("sigma_z", self.sigma_z),
            ("r_a", self.r_a),
            ("l_w", self.l_w),
            ("dz_w", self.dz_w),
            ("l_rep", self.l_rep),
            ("dt_c", self.dt_c),
            ("h", self.h),
            ("tau", self.tau),
            ("tau_wind", self.tau_wind),
            ("t_share", self.t_share),
            ("t_forget", self.t_forget),
            ("r_comm", self.r_comm.unwrap_or(1.0)),
            ("r_init", self.r_init),
            ("k", self.k as f64),
        ];
        for (name, v) in positive {
            if v <= 0.0 {
                return Err(ParamError(format!("{name} = {v} must be > 0")));
            }
        }
        let non_negative = [
            ("omega_max", self.omega_max),
            ("vz_max", self.vz_max),
            ("n_phi", self.n_phi),
            ("n_v", self.n_v),
            ("n_z", self.n_z),
            ("sigma_gps", self.sigma_gps),
            ("sigma_wind", self.sigma_wind),
            ("l0", self.l0),
            ("jitter", self.jitter),
            ("v_i", self.v_i),
            ("t_pause", self.t_pause),
            ("t_skip", self.t_skip),
            ("d_col", self.d_col),
        ];
        for (name, v) in non_negative {
            if v < 0.0 {
                return Err(ParamError(format!("{name} = {v} must be >= 0")));
            }
        }
        for (name, v) in [
            ("p_loss", self.p_loss),
            ("p_gb", self.p_gb),
            ("p_bg", self.p_bg),
            ("p_bad", self.p_bad),
        ] {
            if !(0.0..=1.0).contains(&v) {
                return Err(ParamError(format!("{name} = {v} must be in [0, 1]")));
            }
        }
        if !(self.v_min <= self.v0 && self.v0 <= self.v_max) {
            return Err(ParamError(format!(
                "v_min <= v0 <= v_max violated: v_min = {}, v0 = {}, v_max = {}",
                self.v_min, self.v0, self.v_max
            )));
        }
        if self.z_min >= self.z_max {
            return Err(ParamError(format!(
                "z_min = {} must be < z_max = {}",
                self.z_min, self.z_max
            )));
        }
        let ratio = self.dt_c / self.h;
        if (ratio - ratio.round()).abs() > 1e-9 * ratio || ratio.round() < 1.0 {
            return Err(ParamError(format!(
                "dt_c = {} must be an integer multiple of h = {}",
                self.dt_c, self.h
            )));
        }
        let share = self.t_share / self.dt_c;
        if (share - share.round()).abs() > 1e-9 * share || share.round() < 1.0 {
            return Err(ParamError(format!(
                "t_share = {} must be an integer multiple of dt_c = {}",
                self.t_share, self.dt_c
            )));
        }
        Ok(())
    }

    /// Set a float parameter by its name (used by gain schedules and parameter updates).
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), ParamError> {
        let slot: &mut f64 = match name {
            "g_ali" => &mut self.g_ali,
            "a_ali" => &mut self.a_ali,
            "d0_ali" => &mut self.d0_ali,
            "l_ali" => &mut self.l_ali,
            "g_att" => &mut self.g_att,
            "a_att" => &mut self.a_att,
            "d0_att" => &mut self.d0_att,
            "l_att" => &mut self.l_att,
            "g_acc" => &mut self.g_acc,
            "d0_v" => &mut self.d0_v,
            "l_acc" => &mut self.l_acc,
            "v0" => &mut self.v0,
            "g_z" => &mut self.g_z,
            "d0_z" => &mut self.d0_z,
            "g_w" => &mut self.g_w,
            "g_zw" => &mut self.g_zw,
            "z_alt" => &mut self.z_alt,
            "g_perp" => &mut self.g_perp,
            "g_par" => &mut self.g_par,
            "g_nav" => &mut self.g_nav,
            "phi_target" => &mut self.phi_target,
            "g_rep" => &mut self.g_rep,
            "g_zi" => &mut self.g_zi,
            "n_phi" => &mut self.n_phi,
            "n_v" => &mut self.n_v,
            "n_z" => &mut self.n_z,
            "p_loss" => &mut self.p_loss,
            "l0" => &mut self.l0,
            "jitter" => &mut self.jitter,
            _ => return Err(ParamError(format!("{name} cannot be scheduled"))),
        };
        let old = *slot;
        *slot = value;
        if let Err(e) = self.check() {
            self.set(name, old).ok();
            return Err(e);
        }
        Ok(())
    }

    /// The names that [`Params::set`] accepts.
    pub const SCHEDULABLE: [&'static str; 29] = [
        "g_ali",
        "a_ali",
        "d0_ali",
        "l_ali",
        "g_att",
        "a_att",
        "d0_att",
        "l_att",
        "g_acc",
        "d0_v",
        "l_acc",
        "v0",
        "g_z",
        "d0_z",
        "g_w",
        "g_zw",
        "z_alt",
        "g_perp",
        "g_par",
        "g_nav",
        "phi_target",
        "g_rep",
        "g_zi",
        "n_phi",
        "n_v",
        "n_z",
        "p_loss",
        "l0",
        "jitter",
    ];
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_their_own_check_and_round_trip_json() {
        let p = Params::default();
        p.check().unwrap();
        assert_eq!(Params::from_json(&p.to_json()).unwrap(), p);
        assert_eq!(p.substeps(), 10);
        assert_eq!(p.share_every(), 1);
    }

    #[test]
    fn unknown_and_bad_fields_are_refused() {
        assert!(Params::from_json(r#"{"g_alli": 0.1}"#).is_err());
        assert!(Params::from_json(r#"{"tau": -1.0}"#)
            .unwrap_err()
            .0
            .contains("tau"));
        assert!(Params::from_json(r#"{"h": 0.03}"#)
            .unwrap_err()
            .0
            .contains("multiple"));
        assert!(Params::from_json(r#"{"p_loss": 1.5}"#).is_err());
    }

    #[test]
    fn every_schedulable_name_can_be_set() {
        let mut p = Params::default();
        let values: serde_json::Value = serde_json::from_str(&p.to_json()).unwrap();
        for name in Params::SCHEDULABLE {
            let current = values[name].as_f64().unwrap();
            p.set(name, current * 0.5 + 0.25).unwrap();
        }
        assert!(p.set("tau", 1.0).is_err());
        let mut q = Params::default();
        assert!(q.set("p_loss", 2.0).is_err());
        assert_eq!(
            q.p_loss, 0.0,
            "a refused value leaves the parameter unchanged"
        );
    }
}
