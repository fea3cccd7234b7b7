//! The state broadcast as it crosses the network: a fast, strict reader of its JSON.
//!
//! Every agent process reads every peer's state broadcast (N - 1 of them per broadcast period),
//! and on a machine shared by fifty agent processes the time each one spends per message is the
//! delivery latency of the others. The wire format and its strict rules are defined once, in
//! Python (`flockz.wire`, docs/architecture.md "Wire and log format"); this reader is a fast path
//! for the one hot message type, never a second definition: it accepts a payload only when the
//! Python decoder would accept it with exactly the same values, and otherwise returns `None`, so
//! that the caller hands the payload to the Python decoder, which decides and names the reason.
//! Being stricter than Python costs a slow path; being looser would be a bug, and the tests in
//! `tests/test_wire_fast_path.py` check the Python side on every payload this one accepts.
//!
//! The rules it applies (those of `flockz.wire` for a `State`): at most 1 MiB of UTF-8 JSON; one
//! object with exactly the fields `v, id, seq, tick, t, pos, vel, phi_r` in any order, none
//! twice; `v` the integer 1; `id`, `seq`, `tick` integers in [0, 2^63) written without fraction
//! or exponent; numbers finite, an integer literal standing for a number only when it is exact as
//! a double (|n| <= 2^53); `t >= 0`; `pos`, `vel` arrays of three numbers; `id` below the swarm
//! size when one is given and equal to the id in the key `.../agent/<id>/state`.
//!
//! It also writes the one large message an agent sends every tick, its diagnostics (`Diag`: chosen
//! neighbours, influences, a counter triple per link: about 2 kB at N = 50), as `flockz.wire`
//! defines it; the Python tests decode what it writes with the strict decoder.

use nalgebra::Vector3;
use serde::ser::{SerializeMap, Serializer};
use serde::{Deserialize, Serialize};
use serde_json::value::RawValue;

use crate::link::{LinkCounters, StateMsg};

/// Largest payload any decoder accepts (`flockz.wire.MAX_PAYLOAD`).
pub const MAX_PAYLOAD: usize = 1 << 20;
/// The message version this reader knows (`flockz.wire.VERSION`).
pub const VERSION: u64 = 1;
const MAX_INT: u64 = (1 << 63) - 1;
const MAX_EXACT_INT_AS_FLOAT: u128 = 1 << 53;

/// The fields of a `State`, each still as its JSON text (checked one by one below). Unknown and
/// repeated fields make the whole payload fail to parse.
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawState<'a> {
    #[serde(borrow)]
    v: &'a RawValue,
    #[serde(borrow)]
    id: &'a RawValue,
    #[serde(borrow)]
    seq: &'a RawValue,
    #[serde(borrow)]
    tick: &'a RawValue,
    #[serde(borrow)]
    t: &'a RawValue,
    #[serde(borrow)]
    pos: &'a RawValue,
    #[serde(borrow)]
    vel: &'a RawValue,
    #[serde(borrow)]
    phi_r: &'a RawValue,
}

/// A JSON number literal, split as Python's `json` module splits it: with a fraction or an
/// exponent it is a float, else an integer. `None` if `text` is not a number.
enum Number {
    Integer(i128),
    Float(f64),
}

fn number(text: &str) -> Option<Number> {
    let first = text.as_bytes().first()?;
    if !(first.is_ascii_digit() || *first == b'-') {
        return None; // a string, an array, true/false/null
    }
    if text.bytes().any(|b| matches!(b, b'.' | b'e' | b'E')) {
        // Rust's parse is correctly rounded, as Python's float() is: the same double.
        text.parse::<f64>().ok().map(Number::Float)
    } else {
        // Beyond i128 Python still has an integer, but every rule below refuses it anyway.
        text.parse::<i128>().ok().map(Number::Integer)
    }
}

fn integer(raw: &RawValue) -> Option<u64> {
    match number(raw.get())? {
        Number::Integer(n) if (0..=MAX_INT as i128).contains(&n) => Some(n as u64),
        _ => None,
    }
}

fn real(raw: &RawValue) -> Option<f64> {
    let value = match number(raw.get())? {
        Number::Float(x) => x,
        Number::Integer(n) if n.unsigned_abs() <= MAX_EXACT_INT_AS_FLOAT => n as f64,
        Number::Integer(_) => return None,
    };
    value.is_finite().then_some(value)
}

fn vector(raw: &RawValue) -> Option<Vector3<f64>> {
    let items: Vec<&RawValue> = serde_json::from_str(raw.get()).ok()?;
    match items.as_slice() {
        [x, y, z] => Some(Vector3::new(real(x)?, real(y)?, real(z)?)),
        _ => None,
    }
}

/// The agent id in a state key `flockz/<swarm>/agent/<id>/state`, written as the key grammar
/// writes ids (decimal, no sign, no leading zero). The subscription already fixed the prefix.
fn key_id(key: &str) -> Option<u64> {
    let rest = key.strip_suffix("/state")?;
    let (head, id) = rest.rsplit_once('/')?;
    if !head.ends_with("/agent") || id.is_empty() || (id.len() > 1 && id.starts_with('0')) {
        return None;
    }
    if !id.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    id.parse().ok()
}

/// Read a state broadcast received on `key`; `None` means "not vouched for here": the payload
/// goes to the strict Python decoder, which accepts it or names why not.
pub fn decode_state(key: &str, payload: &[u8], n_agents: Option<u32>) -> Option<StateMsg> {
    if payload.len() > MAX_PAYLOAD {
        return None;
    }
    let raw: RawState<'_> = serde_json::from_slice(payload).ok()?;
    if integer(raw.v)? != VERSION {
        return None;
    }
    let id = integer(raw.id)?;
    if key_id(key)? != id || n_agents.is_some_and(|n| id >= u64::from(n)) {
        return None;
    }
    let t = real(raw.t)?;
    // `t < 0.0` and not `!(t >= 0.0)`: -0.0 is a valid time, as it is for Python's `<`.
    if t < 0.0 {
        return None;
    }
    Some(StateMsg {
        id: u32::try_from(id).ok()?,
        seq: integer(raw.seq)?,
        tick: integer(raw.tick)?,
        t,
        pos: vector(raw.pos)?,
        vel: vector(raw.vel)?,
        phi_r: real(raw.phi_r)?,
    })
}

/// A number that JSON cannot carry (NaN or an infinity) in a message being written.
#[derive(Debug, Clone, PartialEq)]
pub struct NonFinite(pub &'static str);

#[derive(Serialize)]
struct LinkOut {
    delivered: u64,
    dropped: u64,
    late: u64,
}

/// The links as a JSON object keyed by peer id, in the order given.
struct Links<'a>(&'a [(u32, LinkCounters)]);

impl Serialize for Links<'_> {
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        let mut map = serializer.serialize_map(Some(self.0.len()))?;
        for (peer, c) in self.0 {
            let out = LinkOut {
                delivered: c.delivered,
                dropped: c.dropped,
                late: c.late,
            };
            map.serialize_entry(&peer.to_string(), &out)?;
        }
        map.end()
    }
}

#[derive(Serialize)]
struct DiagnosticsOut<'a> {
    v: u64,
    id: u32,
    tick: u64,
    t: f64,
    neighbours: &'a [u32],
    influences: &'a [f64],
    links: Links<'a>,
}

/// An agent's diagnostics (`Diag`) of tick `tick` as compact JSON: `neighbours` and `influences` of
/// the chosen peers, and per link the delivered / dropped / late counts. Refuses non-finite
/// numbers, which JSON cannot carry (serde_json would write them as `null`).
pub fn encode_diagnostics(
    id: u32,
    tick: u64,
    t: f64,
    neighbours: &[u32],
    influences: &[f64],
    links: &[(u32, LinkCounters)],
) -> Result<String, NonFinite> {
    if !t.is_finite() {
        return Err(NonFinite("t"));
    }
    if !influences.iter().all(|x| x.is_finite()) {
        return Err(NonFinite("influences"));
    }
    let msg = DiagnosticsOut {
        v: VERSION,
        id,
        tick,
        t,
        neighbours,
        influences,
        links: Links(links),
    };
    // Serialising plain numbers, strings and sequences into a String cannot fail.
    Ok(serde_json::to_string(&msg).expect("diagnostics serialise"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const KEY: &str = "flockz/demo/agent/1/state";
    const GOOD: &str = r#"{"v":1,"id":1,"seq":12,"tick":12,"t":6.0,"pos":[3.0,0.5,9.75],"vel":[0.75,-0.25,0.05],"phi_r":-0.3}"#;

    fn read(text: &str) -> Option<StateMsg> {
        decode_state(KEY, text.as_bytes(), Some(10))
    }

    #[test]
    fn reads_a_valid_broadcast() {
        let m = read(GOOD).expect("valid");
        assert_eq!((m.id, m.seq, m.tick, m.t), (1, 12, 12, 6.0));
        assert_eq!(m.pos, Vector3::new(3.0, 0.5, 9.75));
        assert_eq!(m.vel, Vector3::new(0.75, -0.25, 0.05));
        assert_eq!(m.phi_r, -0.3);
    }

    #[test]
    fn field_order_whitespace_and_integer_numbers_are_fine() {
        let text = r#" { "phi_r" : 0, "vel":[1,2,3], "pos":[-0,0.0,1e2], "t":-0.0,
                         "tick":0, "seq":0, "id":1, "v":1 } "#;
        let m = read(text).expect("valid");
        assert_eq!(m.phi_r, 0.0);
        assert_eq!(m.pos, Vector3::new(0.0, 0.0, 100.0));
        assert!(m.t == 0.0 && m.t.is_sign_negative());
    }

    #[test]
    fn refuses_what_the_python_decoder_refuses() {
        let cases = [
            GOOD.replace(r#""v":1"#, r#""v":2"#),
            GOOD.replace(r#""v":1"#, r#""v":1.0"#),
            GOOD.replace(r#""v":1"#, r#""v":true"#),
            GOOD.replace(r#""id":1"#, r#""id":2"#), // not the key's id
            GOOD.replace(r#""id":1"#, r#""id":1.0"#),
            GOOD.replace(r#""seq":12"#, r#""seq":-1"#),
            GOOD.replace(r#""seq":12"#, r#""seq":9223372036854775808"#),
            GOOD.replace(r#""tick":12"#, r#""tick":1e1"#),
            GOOD.replace(r#""t":6.0"#, r#""t":-1.0"#),
            GOOD.replace(r#""t":6.0"#, r#""t":1e400"#),
            GOOD.replace(r#""t":6.0"#, r#""t":"6""#),
            GOOD.replace(r#""phi_r":-0.3"#, r#""phi_r":9007199254740993"#),
            GOOD.replace(r#""phi_r":-0.3"#, r#""phi_r":18446744073709551616"#),
            GOOD.replace(r#""phi_r":-0.3"#, r#""phi_r":NaN"#),
            GOOD.replace(r#""phi_r":-0.3"#, r#""phi_r":null"#),
            GOOD.replace("[3.0,0.5,9.75]", "[3.0,0.5]"),
            GOOD.replace("[3.0,0.5,9.75]", "[3.0,0.5,9.75,1]"),
            GOOD.replace("[3.0,0.5,9.75]", r#"{"x":3}"#),
            GOOD.replace(r#","phi_r":-0.3"#, ""),
            GOOD.replace(r#""phi_r":-0.3"#, r#""phi_r":-0.3,"extra":1"#),
            GOOD.replace(r#""phi_r":-0.3"#, r#""phi_r":-0.3,"id":1"#),
            GOOD.replace('}', ""),
            format!("[{GOOD}]"),
            String::new(),
        ];
        for case in &cases {
            assert!(read(case).is_none(), "accepted {case}");
        }
        assert!(decode_state(KEY, b"\xff\xfe", None).is_none());
        assert!(decode_state("flockz/demo/agent/01/state", GOOD.as_bytes(), None).is_none());
        assert!(decode_state("flockz/demo/agent/1/cmd", GOOD.as_bytes(), None).is_none());
        assert!(decode_state(KEY, GOOD.as_bytes(), Some(1)).is_none()); // id 1 in a swarm of 1
        let big = format!("{}{}", " ".repeat(MAX_PAYLOAD), GOOD);
        assert!(read(&big).is_none());
    }

    #[test]
    fn key_ids_follow_the_key_grammar() {
        assert_eq!(key_id("flockz/s/agent/0/state"), Some(0));
        assert_eq!(key_id("flockz/s/agent/42/state"), Some(42));
        for key in [
            "flockz/s/agent//state",
            "flockz/s/agent/+1/state",
            "flockz/s/agent/x/state",
            "flockz/s/vehicle/1/state",
            "flockz/s/agent/1/state/x",
        ] {
            assert_eq!(key_id(key), None, "{key}");
        }
    }

    #[test]
    fn writes_diagnostics_as_compact_json() {
        let links = [
            (
                2,
                LinkCounters {
                    delivered: 5,
                    dropped: 1,
                    late: 0,
                    stale: 3,
                },
            ),
            (
                10,
                LinkCounters {
                    delivered: 7,
                    dropped: 0,
                    late: 2,
                    stale: 0,
                },
            ),
        ];
        let text = encode_diagnostics(0, 4, 2.0, &[10, 2], &[0.5, 1e-7], &links).unwrap();
        assert_eq!(
            text,
            r#"{"v":1,"id":0,"tick":4,"t":2.0,"neighbours":[10,2],"influences":[0.5,1e-7],"links":{"2":{"delivered":5,"dropped":1,"late":0},"10":{"delivered":7,"dropped":0,"late":2}}}"#
        );
        assert_eq!(
            encode_diagnostics(0, 4, 2.0, &[1], &[f64::NAN], &[]),
            Err(NonFinite("influences"))
        );
        assert_eq!(
            encode_diagnostics(0, 4, f64::INFINITY, &[], &[], &[]),
            Err(NonFinite("t"))
        );
    }

    proptest! {
        // Whatever finite doubles a sender writes (shortest round-trip form, as Python's json
        // and serde_json both write them), the reader gets the same bits back.
        #[test]
        fn every_finite_double_reads_back_bit_for_bit(
            vals in proptest::array::uniform8(any::<f64>().prop_filter("finite", |x| x.is_finite())),
            seq in 0u64..=MAX_INT, t in 0.0f64..1e9,
        ) {
            let text = serde_json::json!({
                "v": 1, "id": 1, "seq": seq, "tick": seq, "t": t,
                "pos": [vals[0], vals[1], vals[2]], "vel": [vals[3], vals[4], vals[5]],
                "phi_r": vals[6],
            }).to_string();
            let m = read(&text).expect("valid");
            prop_assert_eq!(m.seq, seq);
            prop_assert_eq!(m.t.to_bits(), t.to_bits());
            for (got, want) in m.pos.iter().chain(m.vel.iter()).zip(&vals[..6]) {
                prop_assert_eq!(got.to_bits(), want.to_bits());
            }
            prop_assert_eq!(m.phi_r.to_bits(), vals[6].to_bits());
        }
    }
}
