//! A scenario as the engine reads it: the swarm size, duration, parameters, gain schedule and
//! intruder plan. Users write TOML that the Python layer validates and resolves into this JSON
//! form; the engine still checks what it is given.

use serde::{Deserialize, Serialize};

use crate::params::{ParamError, Params};

/// Set `param` to `value` at time `t` (applied at the first control tick at or after `t`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Event {
    pub t: f64,
    pub param: String,
    pub value: f64,
}

/// Repeated intruder approaches (docs/model.md section 5).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntruderPlan {
    /// Time the first approach starts (s).
    pub start: f64,
    /// Attack angles in radians, cycled over approaches; 0 = frontal.
    pub attack_angles: Vec<f64>,
    /// Number of approaches; 0 = as many as the duration allows.
    #[serde(default)]
    pub approaches: u64,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    #[serde(default)]
    pub name: String,
    #[serde(default)]
    pub description: String,
    #[serde(default)]
    pub preset: String,
    pub agents: usize,
    /// Duration in seconds; the run has `round(duration / dt_c)` control ticks.
    pub duration: f64,
    /// Control ticks between recorded rows.
    #[serde(default = "one")]
    pub record_every: usize,
    #[serde(default)]
    pub params: Params,
    #[serde(default)]
    pub schedule: Vec<Event>,
    #[serde(default)]
    pub intruder: Option<IntruderPlan>,
}

fn one() -> usize {
    1
}

impl Scenario {
    /// A steady run of `agents` for `duration` seconds with the given parameters.
    pub fn steady(agents: usize, duration: f64, params: Params) -> Self {
        Scenario {
            name: "steady".into(),
            description: String::new(),
            preset: "paper-sim".into(),
            agents,
            duration,
            record_every: 1,
            params,
            schedule: Vec::new(),
            intruder: None,
        }
    }

    pub fn from_json(text: &str) -> Result<Self, ParamError> {
        let s: Scenario =
            serde_json::from_str(text).map_err(|e| ParamError(format!("scenario: {e}")))?;
        s.check()?;
        Ok(s)
    }

    pub fn to_json(&self) -> String {
        serde_json::to_string(self).expect("scenario serialises")
    }

    /// Control ticks in the run.
    pub fn ticks(&self) -> u64 {
        (self.duration / self.params.dt_c).round() as u64
    }

    pub fn check(&self) -> Result<(), ParamError> {
        self.params.check()?;
        if self.agents < 2 {
            return Err(ParamError(format!("agents = {} must be >= 2", self.agents)));
        }
        if self.agents > u32::MAX as usize / 2 {
            return Err(ParamError(format!("agents = {} is too many", self.agents)));
        }
        if !(self.duration.is_finite() && self.duration > 0.0) {
            return Err(ParamError(format!(
                "duration = {} must be > 0",
                self.duration
            )));
        }
        if self.record_every == 0 {
            return Err(ParamError("record_every = 0 must be >= 1".into()));
        }
        let mut probe = self.params.clone();
        for (n, e) in self.schedule.iter().enumerate() {
            if !e.t.is_finite() || e.t < 0.0 {
                return Err(ParamError(format!(
                    "schedule[{n}].t = {} must be >= 0",
                    e.t
                )));
            }
            probe
                .set(&e.param, e.value)
                .map_err(|err| ParamError(format!("schedule[{n}]: {err}")))?;
        }
        if let Some(i) = &self.intruder {
            if !i.start.is_finite() || i.start < 0.0 {
                return Err(ParamError(format!(
                    "intruder.start = {} must be >= 0",
                    i.start
                )));
            }
            if i.attack_angles.iter().any(|a| !a.is_finite()) {
                return Err(ParamError("intruder.attack_angles must be finite".into()));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn minimal_json_takes_defaults() {
        let s = Scenario::from_json(r#"{"agents": 10, "duration": 30}"#).unwrap();
        assert_eq!(s.params, Params::default());
        assert_eq!(s.ticks(), 60);
    }

    #[test]
    fn bad_scenarios_are_refused_with_the_field() {
        assert!(Scenario::from_json(r#"{"agents": 1, "duration": 30}"#)
            .unwrap_err()
            .0
            .contains("agents"));
        assert!(Scenario::from_json(r#"{"agents": 3, "duration": -1}"#)
            .unwrap_err()
            .0
            .contains("duration"));
        let e = Scenario::from_json(
            r#"{"agents": 3, "duration": 1, "schedule": [{"t": 0, "param": "tau", "value": 1}]}"#,
        );
        assert!(e.unwrap_err().0.contains("schedule[0]"));
        assert!(Scenario::from_json(r#"{"agents": 3, "duration": 1, "bogus": 1}"#).is_err());
    }
}
