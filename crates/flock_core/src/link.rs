//! The communication link model (docs/model.md section 6): what agent i knows of peer j is the newest
//! state broadcast by j that has been delivered to i.
//!
//! A broadcast with sequence number `s` on the directed link j -> i is dropped when the horizontal
//! distance exceeds `R_comm` at send time, or by the loss model (Bernoulli or Gilbert-Elliott); if
//! not, it is delivered `L = L0 + U(0, J)` after it was sent. Every fate is drawn from the
//! counter-based generator at `(seed, purpose, j, i, s)`, so the receiver computes the same fate
//! whether it lives in the batch engine or in its own process.

use nalgebra::Vector3;

use crate::geometry::{norm2, Kinematics};
use crate::params::{LossModel, Params};
use crate::rng::{Draws, Purpose};

/// Slack when comparing delivery times with tick times: times are sums of tick periods and
/// latencies, and a message due exactly at a tick must count as delivered by it.
pub const TIME_EPS: f64 = 1e-9;

/// True when the link model delivers every broadcast at once to everyone, every tick: then what
/// each agent knows of each peer is exactly the peer's telemetry of this tick.
pub fn is_perfect(p: &Params) -> bool {
    let lossless = match p.loss_model {
        LossModel::None => true,
        LossModel::Bernoulli => p.p_loss == 0.0,
        LossModel::GilbertElliott => p.p_gb == 0.0 || p.p_bad == 0.0,
    };
    lossless && p.l0 == 0.0 && p.jitter == 0.0 && p.r_comm.is_none() && p.share_every() == 1
}

/// One state broadcast (the wire's `State` message).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateMsg {
    pub id: u32,
    pub seq: u64,
    pub tick: u64,
    /// Send time (sim time, s).
    pub t: f64,
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub phi_r: f64,
}

/// What the link model decided for one message.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Fate {
    Delivered { at: f64 },
    Lost,
    OutOfRange,
}

/// Per-link counters, published in the agent's diagnostics.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LinkCounters {
    pub delivered: u64,
    pub dropped: u64,
    /// Delivered after a newer message of the same peer: discarded.
    pub late: u64,
    /// Offered with a sequence number already seen on this link (replay or duplicate): ignored.
    pub stale: u64,
}

/// The Gilbert-Elliott channel state of one link, advanced lazily to the sequence number at hand
/// so that its state at `s` depends only on the draws at `0..=s`, not on which messages came.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GilbertElliott {
    next_seq: u64,
    bad: bool,
}

impl GilbertElliott {
    /// Whether message `seq` is lost; `seq` must not be below the last one asked about.
    pub fn lost(&mut self, seed: u64, from: u32, to: u32, seq: u64, p: &Params) -> bool {
        let mut lost = false;
        while self.next_seq <= seq {
            let mut d = Draws::at(seed, Purpose::GilbertElliott, from, to, self.next_seq);
            let u = d.uniform();
            self.bad = if self.bad { u >= p.p_bg } else { u < p.p_gb };
            lost = self.bad && d.uniform() < p.p_bad;
            self.next_seq += 1;
        }
        lost
    }
}

/// The fate of `msg` on the link `msg.id -> to`, given the receiver's position at send time.
pub fn link_fate(
    seed: u64,
    to: u32,
    msg: &StateMsg,
    receiver_pos: &Vector3<f64>,
    ge: &mut GilbertElliott,
    p: &Params,
) -> Fate {
    let from = msg.id;
    if let Some(r) = p.r_comm {
        if norm2(msg.pos.x - receiver_pos.x, msg.pos.y - receiver_pos.y) > r {
            return Fate::OutOfRange;
        }
    }
    let lost = match p.loss_model {
        LossModel::None => false,
        LossModel::Bernoulli => {
            p.p_loss > 0.0 && Draws::at(seed, Purpose::Loss, from, to, msg.seq).uniform() < p.p_loss
        }
        LossModel::GilbertElliott => ge.lost(seed, from, to, msg.seq, p),
    };
    if lost {
        return Fate::Lost;
    }
    let jitter = if p.jitter > 0.0 {
        p.jitter * Draws::at(seed, Purpose::Jitter, from, to, msg.seq).uniform()
    } else {
        0.0
    };
    Fate::Delivered {
        at: msg.t + p.l0 + jitter,
    }
}

#[derive(Clone, Debug)]
struct PeerSlot {
    id: u32,
    /// Newest delivered message and when it was delivered.
    known: Option<(StateMsg, f64)>,
    newest_seq: Option<u64>,
    last_offered: Option<u64>,
    pending: Vec<(f64, StateMsg)>,
    ge: GilbertElliott,
    counters: LinkCounters,
}

impl PeerSlot {
    fn new(id: u32) -> Self {
        PeerSlot {
            id,
            known: None,
            newest_seq: None,
            last_offered: None,
            pending: Vec::new(),
            ge: GilbertElliott::default(),
            counters: LinkCounters::default(),
        }
    }

    fn deliver(&mut self, at: f64, msg: StateMsg) {
        if self.newest_seq.is_some_and(|s| msg.seq <= s) {
            self.counters.late += 1;
            return;
        }
        self.counters.delivered += 1;
        self.newest_seq = Some(msg.seq);
        self.known = Some((msg, at));
    }
}

/// The receiving side of agent `me`: one slot per peer currently heard of, sorted by id.
///
/// A slot exists from the first message that reached the radio within range until the peer is
/// forgotten with nothing in flight; then its counters go to `retired` and the slot is dropped, so
/// that memory stays proportional to the peers in range, not to every peer ever met. (Slots of a
/// Gilbert-Elliott link are kept: its channel state depends on the whole sequence history.)
#[derive(Clone, Debug)]
pub struct Receiver {
    pub me: u32,
    pub seed: u64,
    /// Peer ids of `slots`, in the same order: searched on their own because a slot is large and
    /// a binary search over slots would touch a cache line per probe.
    ids: Vec<u32>,
    slots: Vec<PeerSlot>,
    /// Counters of links whose slots were dropped, plus out-of-range messages of peers never heard.
    retired: LinkCounters,
    /// Where the next offer's slot probably is: just after the last one found, since a tick's
    /// broadcasts are offered in the order of their senders' ids. Only a guess, checked before use.
    next: usize,
}

impl Receiver {
    pub fn new(me: u32, seed: u64) -> Self {
        Receiver {
            me,
            seed,
            ids: Vec::new(),
            slots: Vec::new(),
            retired: LinkCounters::default(),
            next: 0,
        }
    }

    /// Counters of links no longer tracked one by one (see the type's documentation).
    pub fn retired_counters(&self) -> LinkCounters {
        self.retired
    }

    /// The slot of `id` (`Ok`) or where it would go (`Err`), as `binary_search` gives them.
    fn find(&self, id: u32) -> Result<usize, usize> {
        match self.ids.get(self.next) {
            Some(&at) if at == id => Ok(self.next),
            _ => self.ids.binary_search(&id),
        }
    }

    fn slot(&mut self, id: u32) -> &mut PeerSlot {
        let at = match self.find(id) {
            Ok(at) => at,
            Err(at) => {
                self.ids.insert(at, id);
                self.slots.insert(at, PeerSlot::new(id));
                at
            }
        };
        self.next = at + 1;
        &mut self.slots[at]
    }

    /// A broadcast of a peer reaches this agent's radio at time `now`; the link model decides
    /// whether and when it is delivered. `my_pos` is this agent's own position at send time.
    /// Returns the fate, or `None` for a message that was ignored (own or already seen).
    pub fn offer(
        &mut self,
        msg: &StateMsg,
        my_pos: &Vector3<f64>,
        now: f64,
        p: &Params,
    ) -> Option<Fate> {
        if msg.id == self.me {
            return None;
        }
        if let Some(r) = p.r_comm {
            // Out of range and never heard: nothing to remember, no slot to make.
            let far = norm2(msg.pos.x - my_pos.x, msg.pos.y - my_pos.y) > r;
            if far && self.find(msg.id).is_err() {
                self.retired.dropped += 1;
                return Some(Fate::OutOfRange);
            }
        }
        let (seed, me) = (self.seed, self.me);
        let slot = self.slot(msg.id);
        if slot.last_offered.is_some_and(|s| msg.seq <= s) {
            slot.counters.stale += 1;
            return None;
        }
        slot.last_offered = Some(msg.seq);
        let fate = link_fate(seed, me, msg, my_pos, &mut slot.ge, p);
        match fate {
            Fate::Delivered { at } if at <= now + TIME_EPS && slot.pending.is_empty() => {
                slot.deliver(at, *msg)
            }
            Fate::Delivered { at } => slot.pending.push((at, *msg)),
            Fate::Lost | Fate::OutOfRange => slot.counters.dropped += 1,
        }
        Some(fate)
    }

    /// Deliver what is due by `now` (in order of delivery time, then sequence) and forget peers
    /// unheard for more than `t_forget`.
    pub fn advance(&mut self, now: f64, p: &Params) {
        let mut idle = false;
        for slot in &mut self.slots {
            if !slot.pending.is_empty() {
                slot.pending
                    .sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.seq.cmp(&b.1.seq)));
                let due = slot
                    .pending
                    .iter()
                    .take_while(|(at, _)| *at <= now + TIME_EPS)
                    .count();
                // Taken out while it is drained, so that no buffer is allocated per step.
                let mut pending = std::mem::take(&mut slot.pending);
                for (at, msg) in pending.drain(..due) {
                    slot.deliver(at, msg);
                }
                slot.pending = pending;
            }
            if let Some((_, heard)) = slot.known {
                if now - heard > p.t_forget + TIME_EPS {
                    slot.known = None;
                }
            }
            idle |= slot.known.is_none() && slot.pending.is_empty();
        }
        if idle && p.loss_model != LossModel::GilbertElliott {
            let retired = &mut self.retired;
            self.slots.retain(|s| {
                let keep = s.known.is_some() || !s.pending.is_empty();
                if !keep {
                    retired.delivered += s.counters.delivered;
                    retired.dropped += s.counters.dropped;
                    retired.late += s.counters.late;
                    retired.stale += s.counters.stale;
                }
                keep
            });
            self.ids.clear();
            self.ids.extend(self.slots.iter().map(|s| s.id));
        }
    }

    /// The peers known at `now`, dead-reckoned to `now` if the parameters ask for it.
    pub fn known(&self, now: f64, p: &Params, out: &mut Vec<Kinematics>) {
        out.clear();
        for slot in &self.slots {
            if let Some((m, _)) = slot.known {
                let pos = if p.dead_reckoning {
                    m.pos + m.vel * (now - m.t)
                } else {
                    m.pos
                };
                out.push(Kinematics::new(m.id, pos, m.vel, m.phi_r));
            }
        }
    }

    /// Counters of every link into this agent, by peer id.
    pub fn counters(&self) -> Vec<(u32, LinkCounters)> {
        self.slots.iter().map(|s| (s.id, s.counters)).collect()
    }

    /// Ids of the peers currently known.
    pub fn known_ids(&self) -> Vec<u32> {
        self.slots
            .iter()
            .filter(|s| s.known.is_some())
            .map(|s| s.id)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(id: u32, seq: u64, t: f64, x: f64) -> StateMsg {
        StateMsg {
            id,
            seq,
            tick: seq,
            t,
            pos: Vector3::new(x, 0.0, 10.0),
            vel: Vector3::new(1.0, 0.0, 0.0),
            phi_r: 0.0,
        }
    }

    #[test]
    fn test_latency_delays_delivery_to_the_first_tick_after_it() {
        let p = Params {
            l0: 0.3,
            ..Params::default()
        };
        let mut r = Receiver::new(0, 1);
        let mut out = Vec::new();
        r.offer(&msg(1, 0, 0.0, 5.0), &Vector3::zeros(), 0.0, &p);
        r.advance(0.0, &p);
        r.known(0.0, &p, &mut out);
        assert!(out.is_empty());
        r.advance(0.5, &p);
        r.known(0.5, &p, &mut out);
        assert_eq!(out.len(), 1);
    }

    #[test]
    fn test_bernoulli_loss_rate_matches_p_loss() {
        let p = Params {
            loss_model: LossModel::Bernoulli,
            p_loss: 0.2,
            ..Params::default()
        };
        let mut r = Receiver::new(0, 9);
        let n = 20_000;
        for s in 0..n {
            r.offer(&msg(1, s, s as f64, 1.0), &Vector3::zeros(), s as f64, &p);
        }
        let c = r.counters()[0].1;
        let rate = c.dropped as f64 / n as f64;
        assert!((rate - 0.2).abs() < 0.015, "loss rate {rate}");
    }

    #[test]
    fn test_gilbert_elliott_losses_come_in_bursts_at_the_stationary_rate() {
        let p = Params {
            loss_model: LossModel::GilbertElliott,
            p_gb: 0.05,
            p_bg: 0.25,
            p_bad: 1.0,
            ..Params::default()
        };
        let mut ge = GilbertElliott::default();
        let n = 100_000u64;
        let (mut lost, mut runs, mut prev) = (0u64, 0u64, false);
        for s in 0..n {
            let l = ge.lost(3, 1, 0, s, &p);
            lost += l as u64;
            runs += (l && !prev) as u64;
            prev = l;
        }
        let rate = lost as f64 / n as f64;
        let stationary = p.p_gb / (p.p_gb + p.p_bg);
        assert!(
            (rate - stationary).abs() < 0.02,
            "rate {rate} vs {stationary}"
        );
        let mean_burst = lost as f64 / runs as f64;
        assert!(
            (mean_burst - 1.0 / p.p_bg).abs() < 0.4,
            "bursts of {mean_burst}"
        );
    }

    #[test]
    fn test_gilbert_elliott_state_does_not_depend_on_which_messages_arrived() {
        let p = Params {
            loss_model: LossModel::GilbertElliott,
            ..Params::default()
        };
        let (mut all, mut some) = (GilbertElliott::default(), GilbertElliott::default());
        let full: Vec<bool> = (0..50).map(|s| all.lost(5, 2, 1, s, &p)).collect();
        for s in (0..50).step_by(7) {
            assert_eq!(some.lost(5, 2, 1, s, &p), full[s as usize]);
        }
    }

    #[test]
    fn test_out_of_range_messages_are_dropped() {
        let p = Params {
            r_comm: Some(10.0),
            ..Params::default()
        };
        let mut r = Receiver::new(0, 1);
        assert_eq!(
            r.offer(&msg(1, 0, 0.0, 20.0), &Vector3::zeros(), 0.0, &p),
            Some(Fate::OutOfRange)
        );
        assert!(matches!(
            r.offer(&msg(1, 1, 0.5, 5.0), &Vector3::zeros(), 0.5, &p),
            Some(Fate::Delivered { .. })
        ));
    }

    #[test]
    fn test_unheard_peer_is_forgotten_after_t_forget() {
        let p = Params::default();
        let mut r = Receiver::new(0, 1);
        let mut out = Vec::new();
        r.offer(&msg(1, 0, 0.0, 1.0), &Vector3::zeros(), 0.0, &p);
        r.advance(p.t_forget, &p);
        r.known(p.t_forget, &p, &mut out);
        assert_eq!(out.len(), 1, "still known at exactly t_forget");
        r.advance(p.t_forget + 0.5, &p);
        r.known(p.t_forget + 0.5, &p, &mut out);
        assert!(out.is_empty());
    }

    #[test]
    fn test_replayed_and_late_messages_never_replace_newer_knowledge() {
        let p = Params {
            l0: 0.0,
            jitter: 2.0,
            ..Params::default()
        };
        let mut r = Receiver::new(0, 4);
        for s in 0..40 {
            r.offer(
                &msg(1, s, s as f64 * 0.5, s as f64),
                &Vector3::zeros(),
                s as f64 * 0.5,
                &p,
            );
        }
        assert_eq!(
            r.offer(&msg(1, 3, 1.5, 3.0), &Vector3::zeros(), 20.0, &p),
            None,
            "replay ignored"
        );
        r.advance(22.0, &p);
        let mut out = Vec::new();
        r.known(22.0, &p, &mut out);
        let c = r.counters()[0].1;
        assert_eq!(c.stale, 1);
        assert!(
            c.late > 0,
            "jitter of 2 s on 0.5 s broadcasts reorders some"
        );
        assert_eq!(c.delivered + c.late, 40);
        assert_eq!(out[0].pos.x, 39.0, "the newest is kept");
    }

    #[test]
    fn test_dead_reckoning_extrapolates_to_now() {
        let p = Params {
            dead_reckoning: true,
            ..Params::default()
        };
        let mut r = Receiver::new(0, 1);
        r.offer(&msg(1, 0, 0.0, 1.0), &Vector3::zeros(), 0.0, &p);
        let mut out = Vec::new();
        r.known(2.0, &p, &mut out);
        assert!((out[0].pos.x - 3.0).abs() < 1e-12);
    }

    proptest::proptest! {
        /// Broadcasts offered in any order of senders, peers first heard between others: each
        /// link keeps its own sequence (a newer one delivered, an old one stale), whichever slot
        /// the last offer found.
        #[test]
        fn every_offer_reaches_its_own_link_in_any_order_of_senders(
            offers in proptest::collection::vec((0u32..12, 0u64..6), 0..80)
        ) {
            let p = Params::default();
            let me = 5;
            let mut r = Receiver::new(me, 1);
            let mut newest: std::collections::BTreeMap<u32, (u64, LinkCounters)> =
                Default::default();
            for &(id, seq) in &offers {
                r.offer(&msg(id, seq, 0.0, 0.0), &Vector3::zeros(), 0.0, &p);
                if id == me {
                    continue;
                }
                let (last, c) = newest.entry(id).or_insert((seq, LinkCounters::default()));
                if c.delivered + c.stale > 0 && seq <= *last {
                    c.stale += 1;
                } else {
                    *last = seq;
                    c.delivered += 1;
                }
            }
            let expected: Vec<(u32, LinkCounters)> =
                newest.into_iter().map(|(id, (_, c))| (id, c)).collect();
            proptest::prop_assert_eq!(r.counters(), expected);
        }
    }
}
