//! One agent's onboard brain: its link-model receiver and its decision (docs/architecture.md,
//! "Agents own their decisions and know only what their links deliver").
//!
//! The batch engine holds N of these; an agent process holds one. Both call exactly these
//! methods in the same order for the same tick, which is what makes a lockstep distributed run
//! and a batch run bit-identical.

use nalgebra::Vector3;

use crate::decision::{decide_with, decision_noise, Decision, PairPath};
use crate::geometry::Kinematics;
use crate::link::{Fate, LinkCounters, Receiver, StateMsg};
use crate::neighbors::{Chosen, TopK};
use crate::params::Params;
use crate::wire::{encode_diagnostics, NonFinite};
use crate::world::Telemetry;

#[derive(Clone, Debug)]
pub struct AgentBrain {
    pub id: u32,
    pub seed: u64,
    receiver: Receiver,
    top: TopK,
    peers: Vec<Kinematics>,
}

impl AgentBrain {
    pub fn new(id: u32, seed: u64) -> Self {
        AgentBrain {
            id,
            seed,
            receiver: Receiver::new(id, seed),
            top: TopK::new(2),
            peers: Vec::new(),
        }
    }

    /// The state broadcast of this tick, if this is a broadcast tick (every `T_share`).
    pub fn broadcast(&self, tel: &Telemetry, p: &Params) -> Option<StateMsg> {
        let every = p.share_every();
        tel.tick.is_multiple_of(every).then(|| StateMsg {
            id: self.id,
            seq: tel.tick / every,
            tick: tel.tick,
            t: tel.t,
            pos: tel.pos,
            vel: tel.vel,
            phi_r: tel.phi_r,
        })
    }

    /// A peer's broadcast reaches this agent at time `now`; `my_pos` is its own telemetry position.
    pub fn receive(
        &mut self,
        msg: &StateMsg,
        my_pos: &Vector3<f64>,
        now: f64,
        p: &Params,
    ) -> Option<Fate> {
        self.receiver.offer(msg, my_pos, now, p)
    }

    /// Decide for the tick of `tel` with what the links have delivered by then.
    pub fn decide(&mut self, tel: &Telemetry, intruders: &[Vector3<f64>], p: &Params) -> Decision {
        self.decide_with(PairPath::Fast, tel, intruders, p)
    }

    /// [`AgentBrain::decide`] through the given pair path (the reference one only to compare).
    pub fn decide_with(
        &mut self,
        path: PairPath,
        tel: &Telemetry,
        intruders: &[Vector3<f64>],
        p: &Params,
    ) -> Decision {
        self.receiver.advance(tel.t, p);
        self.receiver.known(tel.t, p, &mut self.peers);
        let own = Kinematics::new(self.id, tel.pos, tel.vel, tel.phi_r);
        let noise = decision_noise(self.seed, self.id, tel.tick, p);
        decide_with(path, &own, &self.peers, intruders, noise, p, &mut self.top)
    }

    /// The neighbours chosen at the last decision, most influential first.
    pub fn chosen(&self) -> &[Chosen] {
        self.top.chosen()
    }

    pub fn link_counters(&self) -> Vec<(u32, LinkCounters)> {
        self.receiver.counters()
    }

    /// This agent's diagnostics (`Diag`) of tick `tick` as JSON (see `wire.rs`): the neighbours
    /// chosen at its last decision, their influences and every link's counters.
    pub fn diagnostics(&self, tick: u64, t: f64) -> Result<String, NonFinite> {
        let (ids, influences): (Vec<u32>, Vec<f64>) =
            self.chosen().iter().map(|c| (c.id, c.influence())).unzip();
        encode_diagnostics(self.id, tick, t, &ids, &influences, &self.link_counters())
    }

    pub fn known_ids(&self) -> Vec<u32> {
        self.receiver.known_ids()
    }
}
