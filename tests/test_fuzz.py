"""Fuzzing every decoder: malformed input is counted and refused, never a crash.

docs/architecture.md: "Invalid messages ... are counted and dropped, never crash a process." Each
decoder here is fed at least 10,000 generated malformed inputs (hypothesis): every wire message
type (structural and byte-level mutations of a valid message, and forged keys for
``decode_on_key``), the scenario loader (``Scenario.from_toml`` and ``Scenario.from_dict``), and
the MCAP reader path (``summarize_log``, ``read_log``, ``iter_raw``, ``read_attachment``) on
corrupted files. The only exceptions allowed out are the decoders' own (``WireError``,
``ScenarioError``; a cut log is *reported*, not raised, unless strict reading asked for
``TruncatedLogError``), and each rejection is counted.

Cost: Hypothesis spends about half a millisecond per example on this machine whatever the
strategy, so each example feeds every message type at once (one mutation plan, applied to each
type's valid example) rather than running one 10,000-example test per type.
"""

from __future__ import annotations

import json
import math
import re
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
from hypothesis import HealthCheck, Phase, example, given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType

from flockz.bus import keys, wire
from flockz.logs import mcap as mcaplog
from flockz.model.scenario import Scenario, ScenarioError

#: Whole campaigns or fuzzers: out of the quick loop.
pytestmark = pytest.mark.slow

EXAMPLES = 10_000
FUZZ = settings(
    max_examples=EXAMPLES,
    deadline=None,
    database=None,
    # Only generation: a failure is reported with its input; shrinking it is for a person's run.
    phases=[Phase.explicit, Phase.reuse, Phase.generate],
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
TYPES = tuple(wire.TYPES)
SCENARIO_DIR = Path(__file__).resolve().parent.parent / "python" / "flockz" / "scenarios"

# --- cheap strategies -------------------------------------------------------------------------

# Values that may stand where a field's value was: wrong types, non-finite and huge numbers,
# numbers just past a range, odd strings, containers.
_NUMBERS = st.one_of(
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0, -1, 2**53 + 1, 2**63, -0.0, 1e308, 5e-324]),
)
_LEAVES = st.one_of(st.none(), st.booleans(), _NUMBERS, st.text(max_size=6))
JSON_VALUES = st.one_of(
    _LEAVES,
    st.lists(_LEAVES, max_size=4),
    st.dictionaries(st.text(max_size=4), _LEAVES, max_size=3),
)
_BYTE_OPS = ("truncate", "flip", "insert", "delete", "replace", "random", "duplicate_key", "deep", "bom")
_STRUCT_OPS = ("replace", "delete", "add", "version", "not_object", "rename", "nest", "empty_vector")


@st.composite
def byte_plans(draw: st.DrawFn) -> tuple[str, float, int, bytes]:
    """(op, where as a fraction, how many, bytes): a mutation applicable to any payload.

    The op, place and count come from one integer: each draw costs Hypothesis bookkeeping.
    """
    n = draw(st.integers(min_value=0, max_value=2**32 - 1))
    op = _BYTE_OPS[n % len(_BYTE_OPS)]
    return op, ((n >> 8) % 10_007) / 10_007, 1 + (n >> 4) % 8, draw(st.binary(min_size=1, max_size=6))


def mutate_bytes(data: bytes, plan: tuple[str, float, int, bytes]) -> bytes:
    op, where, count, blob = plan
    pos = min(int(where * len(data)), len(data) - 1)
    if op == "truncate":
        return data[:pos]
    if op == "flip":
        out = bytearray(data)
        for k in range(count):
            out[(pos + 7 * k) % len(out)] ^= blob[k % len(blob)] or 0x20
        return bytes(out)
    if op == "insert":
        return data[:pos] + blob + data[pos:]
    if op == "delete":
        return data[:pos] + data[pos + count :]
    if op == "replace":
        return data[:pos] + blob + data[pos + len(blob) :]
    if op == "random":
        return blob * count
    if op == "duplicate_key":
        return data.replace(b"{", b'{"v":1,', 1)
    if op == "deep":
        return b"[" * (count * 20_000) + b"]" * (count * 20_000)
    return b"\xef\xbb\xbf" + data  # a byte-order mark: not JSON


@st.composite
def struct_plans(draw: st.DrawFn) -> tuple[str, int, Any]:
    """(op, which field, new value): a mutation applicable to any message type."""
    n = draw(st.integers(min_value=0, max_value=2**16 - 1))
    return _STRUCT_OPS[n % len(_STRUCT_OPS)], n // len(_STRUCT_OPS), draw(JSON_VALUES)


def mutate_message(msg_type: str, plan: tuple[str, int, Any]) -> bytes:
    op, index, value = plan
    msg: Any = wire.example(msg_type)
    names = list(msg)
    name = names[index % len(names)]
    if op == "replace":
        msg[name] = value
    elif op == "delete":
        del msg[name]
    elif op == "add":
        msg[f"x{index}"] = value
    elif op == "version":
        msg["v"] = value if value != wire.VERSION else wire.VERSION + 1
    elif op == "not_object":
        msg = [msg] if index % 2 else value
    elif op == "rename":
        msg[name.upper() + "_"] = msg.pop(name)
    elif op == "nest":
        msg[name] = {name: msg[name]}
    else:
        # A vector or list emptied, or a scalar turned into an empty array.
        msg[name] = []
    # allow_nan: NaN and Infinity tokens are exactly what a broken sender would put on the wire.
    return json.dumps(msg, allow_nan=True).encode()


_KEY_PARTS = st.sampled_from(
    ["flockz", "agent", "vehicle", "intruder", "state", "cmd", "telemetry", "diag", "params", "clock"]
    + ["sim", "status", "events", "alive", "fz", "*", "**", "$*", "007", "-1", "3", "4", "", "é", "a b"]
)
_RANDOM_KEYS = st.lists(_KEY_PARTS, min_size=0, max_size=6).map("/".join)
# Near misses of real keys: right shape, one piece wrong (prefix, swarm, id, kind).
_KEY_SHAPES = [
    "agent/{}/state",
    "agent/{}/cmd",
    "vehicle/{}/telemetry",
    "intruder/{}/state",
    "alive/agent/{}",
]
_STRUCTURED_KEYS = st.tuples(
    st.sampled_from(["flockz", "flockz", "Flockz", "flockz/"]),
    st.sampled_from(["demo", "fz", "", "*", "a b", "x" * 65]),
    st.sampled_from([*_KEY_SHAPES, "clock", "params", "events", "sim/status", "agent/{}/state/"]),
    st.sampled_from(["0", "1", "3", "007", "-1", "18446744073709551616", "*", ""]),
).map(lambda t: f"{t[0]}/{t[1]}/{t[2].format(t[3])}")


def check_counted(counts: Counter[str], rejections: wire.Rejections, kinds: tuple[str, ...]) -> None:
    """Every input fed was either accepted (still valid) or counted as rejected, and at least
    :data:`EXAMPLES` malformed inputs were refused for each kind."""
    for kind in kinds:
        fed, accepted = counts[f"{kind}:fed"], counts[f"{kind}:accepted"]
        rejected = rejections.count(kind=kind)
        assert fed == accepted + rejected, (kind, fed, accepted, rejected)
        assert rejected >= EXAMPLES, (kind, rejected, fed, rejections.as_dict().get(kind))


def feed(counts: Counter[str], rejections: wire.Rejections, msg_type: str, data: bytes) -> None:
    counts[f"{msg_type}:fed"] += 1
    result = rejections.decode(msg_type, msg_type, data)
    if result is not None:
        # Accepted: then it really is a valid message (the mutation happened to keep it so).
        assert wire.validate(msg_type, result) == result
        counts[f"{msg_type}:accepted"] += 1


# --- wire --------------------------------------------------------------------------------------


def test_every_message_type_counts_and_refuses_malformed_messages_and_forged_keys() -> None:
    # Each example feeds every type two inputs, a structural and a byte-level mutation of a
    # valid message, and decode_on_key two forged keys (one random, one a near miss).
    rejections = wire.Rejections()
    counts: Counter[str] = Counter()
    encoded = {t: wire.encode(t, wire.example(t)) for t in TYPES}
    state = encoded["State"]

    # One structural mutation for each reason asserted below, run before the generated ones: the
    # generator finds them all in almost every run but not in every one (once a whole run counted
    # no "non_finite"), and the assertion must not hang on what a random generator draws.
    @FUZZ
    @example(("replace", 3, float("nan")), ("flip", 0.5, 1, b"\x01"), "flockz", "flockz/demo/agent/1/state")
    @example(("delete", 1, None), ("truncate", 0.5, 1, b"\x01"), "", "flockz/demo/clock")
    @example(("add", 0, 1), ("insert", 0.5, 1, b"{"), "agent", "flockz/demo/agent/3/state")
    @example(("replace", 1, "x"), ("random", 0.0, 3, b"\xff"), "flockz/demo", "flockz//agent/1/state")
    @example(("version", 0, 99), ("bom", 0.0, 1, b"\x01"), "*", "flockz/demo/agent/007/state")
    @example(("not_object", 0, 5), ("delete", 0.2, 4, b"\x01"), "a b", "Flockz/demo/agent/1/state")
    @given(struct_plans(), byte_plans(), _RANDOM_KEYS, _STRUCTURED_KEYS)
    def run(
        struct_plan: tuple[str, int, Any], byte_plan: tuple[str, float, int, bytes], key: str, near_key: str
    ) -> None:
        for msg_type in TYPES:
            feed(counts, rejections, msg_type, mutate_message(msg_type, struct_plan))
            feed(counts, rejections, msg_type, mutate_bytes(encoded[msg_type], byte_plan))
        for candidate in (key, near_key):
            counts["key:fed"] += 1
            try:
                wire.decode_on_key(candidate, state)
            except wire.WireError as exc:
                rejections.add("key", exc.reason)
            else:
                # Only agent 1's own broadcast key fits agent 1's State.
                counts["key:accepted"] += 1
                assert candidate == keys.state_key(keys.parse_key(candidate).swarm, 1)

    run()
    # A replacement can be a valid value for its field (a float for a float), a flipped digit
    # a valid number: most mutations are not, and at least 10,000 per type were refused.
    check_counted(counts, rejections, TYPES)
    check_counted(counts, rejections, ("key",))
    reasons = {reason for per_kind in rejections.as_dict().values() for reason in per_kind}
    assert {"non_finite", "missing_field", "extra_field", "type", "version", "not_object"} <= reasons
    assert {"json", "bad_key", "id_mismatch"} <= reasons


# --- scenarios --------------------------------------------------------------------------------


def _content(text: str) -> str:
    # Comments and blank lines removed, so that mutations land on what the loader reads. (A '#'
    # inside a string would be cut too; the bundled scenarios have none.)
    lines = (line.split("#", 1)[0].rstrip() for line in text.splitlines())
    return "".join(f"{line}\n" for line in lines if line)


SCENARIO_TEXTS = [_content(p.read_text()) for p in sorted(SCENARIO_DIR.glob("*.toml"))]
_NUMBER_RE = re.compile(r"(?<![\w.])-?\d+(\.\d+)?([eE]-?\d+)?")
_TOML_SNIPPETS = st.sampled_from(
    [
        "-1",
        "1e999",
        "nan",
        "inf",
        "-inf",
        '"x"',
        "[]",
        "{}",
        "0",
        "1e-400",
        "true",
        "[1, 2]",
        "99999999999999999999",
    ]
    + ["\n[params]\n", "\n[[schedule]]\n", "= =", '"""', "\x00", "\ud800", "0x10", "1_000", "+0.5", "[params"]
)
# Python values from_dict may be handed that TOML cannot even express.
_PY_ODDITIES = st.sampled_from(
    [float("nan"), math.inf, (1, 2), {1, 2}, b"bytes", object(), -0.0, 10**400, ""]
)


_TOML_OPS = ("number", "insert", "truncate", "delete_line", "duplicate_line", "bytes")


@st.composite
def toml_plans(draw: st.DrawFn) -> tuple[int, str, float, int, str]:
    """(which text, op, where, which number, snippet)."""
    n = draw(st.integers(min_value=0, max_value=2**32 - 1))
    return (
        n % len(SCENARIO_TEXTS),
        _TOML_OPS[(n >> 4) % len(_TOML_OPS)],
        ((n >> 8) % 10_007) / 10_007,
        n >> 24,
        draw(_TOML_SNIPPETS),
    )


def mutate_toml(plan: tuple[int, str, float, int, str]) -> str | bytes:
    which, op, where, k, snippet = plan
    text = SCENARIO_TEXTS[which]
    pos = int(where * len(text))
    if op == "number":
        numbers = list(_NUMBER_RE.finditer(text))
        if numbers:
            m = numbers[k % len(numbers)]
            return text[: m.start()] + snippet + text[m.end() :]
        return text + snippet
    if op == "insert":
        return text[:pos] + snippet + text[pos:]
    if op == "truncate":
        return text[:pos]
    lines = text.splitlines(keepends=True)
    i = k % len(lines)
    if op == "delete_line":
        return "".join(lines[:i] + lines[i + 1 :])
    if op == "duplicate_line":
        return "".join(lines[: i + 1] + lines[i:])
    return text.encode("utf-8")[:pos] + b"\xff\xfe" + text.encode("utf-8")[pos:]


def _leaf_paths(doc: Any, prefix: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    if isinstance(doc, dict):
        return [prefix] + [p for key, value in doc.items() for p in _leaf_paths(value, (*prefix, key))]
    if isinstance(doc, list):
        return [prefix] + [p for i, value in enumerate(doc) for p in _leaf_paths(value, (*prefix, i))]
    return [prefix]


def mutate_document(doc: Any, k: int, value: Any) -> Any:
    paths = _leaf_paths(doc)
    path = paths[k % len(paths)]
    if not path:
        return value
    copy = json.loads(json.dumps(doc))
    target = copy
    for step in path[:-1]:
        target = target[step]
    target[path[-1]] = value
    return copy


def test_scenario_loader_refuses_malformed_toml_and_documents_with_a_scenario_error() -> None:
    import tomllib

    documents = [tomllib.loads(text) for text in SCENARIO_TEXTS]
    rejections = wire.Rejections()  # the same counter the processes use, kinds "toml" and "dict"
    counts: Counter[str] = Counter()

    def load(kind: str, loader: Callable[[Any], Scenario], source: Any) -> None:
        counts[f"{kind}:fed"] += 1
        try:
            loader(source)
        except ScenarioError as exc:
            assert str(exc)  # an error names what is wrong
            rejections.add(kind, "scenario")
        else:
            counts[f"{kind}:accepted"] += 1

    def from_toml(text: str | bytes) -> Scenario:
        return Scenario.from_toml(text, source="fuzz.toml")

    def from_dict(doc: Any) -> Scenario:
        return Scenario.from_dict(doc, source="fuzz")

    values = st.one_of(JSON_VALUES, _PY_ODDITIES)
    where = st.integers(min_value=0, max_value=200)

    @FUZZ
    @given(toml_plans(), toml_plans(), where, values, where, values)
    def run(
        plan_a: tuple[int, str, float, int, str],
        plan_b: tuple[int, str, float, int, str],
        k_a: int,
        value_a: Any,
        k_b: int,
        value_b: Any,
    ) -> None:
        # Two inputs per loader and example: some mutations leave a valid scenario (a deleted
        # optional line), and each loader must still refuse at least 10,000.
        for plan, k, value in ((plan_a, k_a, value_a), (plan_b, k_b, value_b)):
            text = mutate_toml(plan)
            load("toml", from_toml, text)
            doc = mutate_document(documents[plan[0]], k, value)
            load("dict", from_dict, doc)

    run()
    check_counted(counts, rejections, ("toml", "dict"))


# --- MCAP logs --------------------------------------------------------------------------------


LOG_TICKS = 4
LOG_MESSAGES = 2 * LOG_TICKS


def make_log(path: Path, compression: CompressionType) -> bytes:
    """A small but complete flockz log: several chunks, two schemas, metadata, an attachment."""
    with mcaplog.McapLogger(
        path,
        mcaplog.run_metadata("fuzz", "demo", 1),
        {mcaplog.SCENARIO_ATTACHMENT: b'name = "demo"\n'},
        chunk_size=256,
        compression=compression,
    ) as log:
        # Small on purpose: each example reads the file twice, and 10,000 examples must stay cheap.
        for tick in range(LOG_TICKS):
            clock = {**wire.example("Clock"), "tick": tick, "t": tick * 0.5}
            log.log(keys.clock_key("fuzz"), clock, 1_000 + tick)
            msg = {**wire.example("State"), "id": 0, "seq": tick, "tick": tick}
            log.log(keys.state_key("fuzz", 0), msg, 1_000 + tick)
    return path.read_bytes()


_LOG_OPS = ("truncate", "flip", "overwrite", "insert", "zero", "append")


@st.composite
def log_plans(draw: st.DrawFn) -> tuple[int, str, float, int, bytes]:
    """(which base log, op, where, how many, bytes)."""
    n = draw(st.integers(min_value=0, max_value=2**32 - 1))
    op = _LOG_OPS[(n >> 1) % len(_LOG_OPS)]
    return (
        n % 2,
        op,
        ((n >> 8) % 10_007) / 10_007,
        1 + (n >> 4) % 16,
        draw(st.binary(min_size=1, max_size=16)),
    )


def corrupt(data: bytes, plan: tuple[int, str, float, int, bytes]) -> bytes:
    _, op, where, count, blob = plan
    pos = min(int(where * len(data)), len(data) - 1)
    if op == "truncate":
        out = data[:pos]
    elif op == "flip":
        flipped = bytearray(data)
        for k in range(count):
            flipped[(pos + 13 * k) % len(flipped)] ^= blob[k % len(blob)] or 0x01
        out = bytes(flipped)
    elif op == "overwrite":
        out = data[:pos] + blob * count + data[pos + len(blob) * count :]
    elif op == "insert":
        out = data[:pos] + blob + data[pos:]
    elif op == "zero":
        out = data[:pos] + bytes(count * 4) + data[pos + count * 4 :]
    else:
        out = data + blob * count
    # Malformed every time: a mutation that happened to rewrite the same bytes gets a tail.
    return out if out != data else data + b"\x00"


def test_mcap_reader_reports_or_refuses_every_corrupted_log(tmp_path: Path) -> None:
    bases = [
        make_log(tmp_path / "zstd.mcap", CompressionType.ZSTD),
        make_log(tmp_path / "none.mcap", CompressionType.NONE),
    ]
    for name in ("zstd.mcap", "none.mcap"):
        reference = mcaplog.summarize_log(tmp_path / name)
        assert not reference.truncated and reference.message_count == LOG_MESSAGES
    target = tmp_path / "corrupt.mcap"
    rejections = wire.Rejections()
    counts: Counter[str] = Counter()

    @FUZZ
    @given(log_plans())
    def run(plan: tuple[int, str, float, int, bytes]) -> None:
        target.write_bytes(corrupt(bases[plan[0]], plan))
        counts["mcap:fed"] += 1
        summary = mcaplog.summarize_log(target)  # must not raise: a broken file is reported
        outcome = "reported" if summary.truncated or summary.error is not None else ""
        try:
            messages = list(mcaplog.read_log(target, strict=False))
        except wire.WireError:
            outcome = outcome or "payload"  # a message's bytes hit: refused by the wire parser
        else:
            assert len(messages) == summary.message_count
        if counts["mcap:fed"] % 10 == 0:
            # The rest of the reader path, on a tenth of the inputs (each call reads the file).
            try:
                for _ in mcaplog.iter_raw(target, strict=True):
                    pass
            except mcaplog.TruncatedLogError:
                assert summary.truncated
            else:
                assert not summary.truncated
            mcaplog.read_attachment(target, mcaplog.SCENARIO_ATTACHMENT)
        if outcome:
            rejections.add("mcap", outcome)
        else:
            # Read to the end without complaint: the bytes hit something no reader checks (the
            # chunk CRCs are not verified, an index or statistics record after the data).
            counts["mcap:accepted"] += 1

    run()
    fed, accepted = counts["mcap:fed"], counts["mcap:accepted"]
    assert fed >= EXAMPLES and fed == accepted + rejections.count("mcap")
    assert rejections.count("mcap", "reported") >= fed // 2, rejections.as_dict()


@pytest.mark.parametrize("cut", [0, 1, 8, 100, 400])
def test_cut_logs_are_summarised_up_to_the_cut_and_reported_truncated(tmp_path: Path, cut: int) -> None:
    data = make_log(tmp_path / "full.mcap", CompressionType.ZSTD)
    cut_file = tmp_path / "cut.mcap"
    cut_file.write_bytes(data[: len(data) - cut] if cut else data[:0])
    summary = mcaplog.summarize_log(cut_file)
    assert summary.truncated
    assert summary.message_count <= LOG_MESSAGES
