//! An agent process's inbox: which of the state broadcasts it hears it admits, before the link
//! model decides their fate (docs/architecture.md, "Wire and log format": messages of another run,
//! an agent's own echo and replayed sequence numbers are counted and dropped).
//!
//! The rules are the run's, not the wire format's (that is [`crate::wire`]): a message's tick must
//! be one of the run's (`tick <= ticks`), its time the sim's exact time of that tick
//! (`t == tick * dt_c`, the product the sim computes, bit for bit), its sender another agent, and
//! its sequence number above the last one admitted from that sender. The agent process applies
//! the first two to every message kind it receives and all four to state broadcasts, in this
//! order; the reason a message is refused is the name it is counted under.

use std::collections::HashMap;

use crate::link::StateMsg;

/// Why the inbox refused a message (its [`reason`](Refusal::reason) is the counter's name).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Refusal {
    /// A tick beyond the run's last.
    TickRange,
    /// A time that is not exactly `tick * dt_c`: not sent by this run's sim clock.
    InconsistentTime,
    /// This agent's own broadcast, heard back (another session speaking for it).
    Own,
    /// A sequence number at or below the last one admitted from its sender.
    ReplayedSeq,
}

impl Refusal {
    /// The name the agent counts the refusal under.
    pub fn reason(self) -> &'static str {
        match self {
            Refusal::TickRange => "tick_range",
            Refusal::InconsistentTime => "inconsistent_time",
            Refusal::Own => "own",
            Refusal::ReplayedSeq => "replayed_seq",
        }
    }

    /// Whether the message still belonged to the run (it is counted as received, then dropped).
    pub fn of_this_run(self) -> bool {
        matches!(self, Refusal::Own | Refusal::ReplayedSeq)
    }
}

/// One agent's inbox for a run of `ticks` control ticks of `dt_c` seconds.
#[derive(Clone, Debug)]
pub struct Inbox {
    id: u32,
    ticks: u64,
    dt_c: f64,
    last_seq: HashMap<u32, u64>,
}

impl Inbox {
    pub fn new(id: u32, ticks: u64, dt_c: f64) -> Self {
        Inbox {
            id,
            ticks,
            dt_c,
            last_seq: HashMap::new(),
        }
    }

    /// Whether a message stamped `tick`, `t` belongs to this run.
    pub fn timely(&self, tick: u64, t: f64) -> Result<(), Refusal> {
        if tick > self.ticks {
            return Err(Refusal::TickRange);
        }
        // The sim's times are `tick * dt_c` exactly (a u64 below 2^53 converts exactly, as
        // Python's int-times-float does); anything else was not sent by it.
        #[allow(clippy::float_cmp)]
        if t != tick as f64 * self.dt_c {
            return Err(Refusal::InconsistentTime);
        }
        Ok(())
    }

    /// The replay guard: admit `seq` from `sender` only above the last one admitted.
    pub fn accept_seq(&mut self, sender: u32, seq: u64) -> bool {
        match self.last_seq.get(&sender) {
            Some(&last) if seq <= last => false,
            _ => {
                self.last_seq.insert(sender, seq);
                true
            }
        }
    }

    /// Admit a peer's state broadcast: of this run, not this agent's own, a new sequence number.
    pub fn admit(&mut self, msg: &StateMsg) -> Result<(), Refusal> {
        self.timely(msg.tick, msg.t)?;
        if msg.id == self.id {
            return Err(Refusal::Own);
        }
        if !self.accept_seq(msg.id, msg.seq) {
            return Err(Refusal::ReplayedSeq);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn msg(id: u32, seq: u64, tick: u64, t: f64) -> StateMsg {
        StateMsg {
            id,
            seq,
            tick,
            t,
            pos: Vector3::zeros(),
            vel: Vector3::zeros(),
            phi_r: 0.0,
        }
    }

    #[test]
    fn admits_a_peer_of_the_run_once_per_sequence_number() {
        let mut inbox = Inbox::new(0, 100, 0.5);
        assert_eq!(inbox.admit(&msg(3, 1, 2, 1.0)), Ok(()));
        assert_eq!(inbox.admit(&msg(3, 1, 2, 1.0)), Err(Refusal::ReplayedSeq));
        assert_eq!(inbox.admit(&msg(3, 0, 0, 0.0)), Err(Refusal::ReplayedSeq));
        assert_eq!(inbox.admit(&msg(3, 2, 4, 2.0)), Ok(()));
        // Each sender has its own sequence.
        assert_eq!(inbox.admit(&msg(4, 1, 2, 1.0)), Ok(()));
    }

    #[test]
    fn refuses_ticks_and_times_not_of_the_run_before_anything_else() {
        let mut inbox = Inbox::new(0, 100, 0.1);
        assert_eq!(inbox.admit(&msg(3, 1, 101, 10.1)), Err(Refusal::TickRange));
        assert_eq!(inbox.admit(&msg(3, 1, 100, 10.0)), Ok(()));
        // 3 * 0.1 is 0.30000000000000004, and only that is the sim's time of tick 3.
        assert_eq!(inbox.timely(3, 0.3), Err(Refusal::InconsistentTime));
        assert_eq!(inbox.timely(3, 3.0 * 0.1), Ok(()));
        // A refused message leaves the sequence untouched: its sender's next one is admitted.
        assert_eq!(
            inbox.admit(&msg(5, 7, 3, 0.3)),
            Err(Refusal::InconsistentTime)
        );
        assert_eq!(inbox.admit(&msg(5, 7, 3, 3.0 * 0.1)), Ok(()));
    }

    #[test]
    fn its_own_echo_is_refused_and_does_not_touch_the_guard() {
        let mut inbox = Inbox::new(2, 10, 0.5);
        assert_eq!(inbox.admit(&msg(2, 5, 2, 1.0)), Err(Refusal::Own));
        assert!(inbox.accept_seq(2, 1));
        assert!(Refusal::Own.of_this_run() && Refusal::ReplayedSeq.of_this_run());
        assert!(!Refusal::TickRange.of_this_run() && !Refusal::InconsistentTime.of_this_run());
    }
}
