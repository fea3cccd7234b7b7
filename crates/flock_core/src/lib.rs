//! flock_core: the bio-inspired 3D flocking model of Verdoucq et al. (docs/model.md), exact and fast.
//!
//! One file per concept of the paper: [`interaction`] (the four pairwise terms), [`neighbors`]
//! (influence and the k most influential), [`arena`], [`navigation`], [`intruder`],
//! [`decision`] (the one decision function; [`pair_lanes`] its fast pair path, [`run_lanes`]
//! the same path for runs side by side), [`dynamics`],
//! [`link`], [`rng`] (with [`ziggurat`], its normals), [`metrics`], [`summary`] (the run
//! summary); [`world`] and [`agent`] are the simulator's and an agent's sides, [`engine`] the
//! batch engine, [`wire`] the fast reader of the state broadcasts agents exchange, [`inbox`]
//! which of them an agent admits.
//! The Python bindings live in `python.rs`, behind the `python` feature.

pub mod agent;
pub mod arena;
pub mod bench;
pub mod decision;
pub mod dynamics;
pub mod engine;
pub mod exp;
pub mod geometry;
pub mod inbox;
pub mod interaction;
pub mod intruder;
pub mod link;
pub mod metrics;
pub mod navigation;
pub mod neighbors;
pub mod pair_lanes;
pub mod params;
pub mod rng;
pub mod run_lanes;
pub mod scenario;
pub mod summary;
pub mod trig;
pub mod wire;
pub mod world;
pub mod ziggurat;

#[cfg(feature = "python")]
mod python;

pub use agent::AgentBrain;
pub use decision::{decide, decide_reference, Decision, PairPath};
pub use engine::{simulate, simulate_many, simulate_with, Run, RunOptions};
pub use params::{LossModel, ParamError, Params};
pub use scenario::Scenario;
pub use summary::{Summary, SummaryAccumulator};
pub use world::{Telemetry, World};
