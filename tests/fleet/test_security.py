"""A secure swarm on loopback: mutual TLS keeps strangers out, access rules keep members in their lane.

Everything here runs real Zenoh sessions against a router configured by :mod:`flockz.fleet.secure`
(mutual TLS, ``access_control`` on certificate common names). A message the rules deny must not
reach any subscriber; to tell "denied" from "slow", each denied put is followed by an allowed
one on the same session and link, which Zenoh delivers in order: once the allowed one is in, the
denied ones would have been too.
"""

from __future__ import annotations

import json
import re
import shutil
import signal
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh
from cryptography import x509
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from flockz.bus import keys, transport, wire
from flockz.cli import fleet as commands_fleet
from flockz.fleet import certs, secure
from flockz.logs import mcap as mcaplog
from harness import RouterProcess, cli, needs_processes
from harness import wait_for as harness_wait_for

#: Every test here starts processes (or a router) of its own.
pytestmark = pytest.mark.slow

SWARM = "sectest"
N_AGENTS = 5
TIMEOUT = 30.0
# How long a denied message is given to (not) arrive after an allowed one sent later did.
SETTLE = 0.3
REPO = Path(__file__).resolve().parents[2]
DEPLOY_ZENOH = REPO / "deploy" / "zenoh"


def wait_for(condition: Callable[[], bool], timeout: float = TIMEOUT) -> bool:
    """The harness's poller, bounded by this file's timeout unless told otherwise."""
    return harness_wait_for(condition, timeout)


class Collector:
    """Keys and payloads of every sample a subscriber received, safe to read from the test thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._items: list[tuple[str, bytes]] = []

    def __call__(self, sample: zenoh.Sample) -> None:
        with self._lock:
            self._items.append((str(sample.key_expr), transport.payload_bytes(sample)))

    @property
    def items(self) -> list[tuple[str, bytes]]:
        with self._lock:
            return list(self._items)

    def keys(self) -> list[str]:
        return [k for k, _ in self.items]

    def has(self, key: str, payload: bytes | None = None) -> bool:
        return any(k == key and (payload is None or p == payload) for k, p in self.items)


def state(ident: int, seq: int = 1) -> bytes:
    return wire.encode("State", {**wire.example("State"), "id": ident, "seq": seq})


def valid_message(key: str) -> bytes:
    """A wire-valid payload for ``key``: a denied message is denied for who sent it, not for what."""
    parsed = keys.parse_key(key)
    msg_type = keys.MESSAGE_TYPE[parsed.kind]
    msg = wire.example(msg_type)
    if parsed.id is not None:
        msg["k" if parsed.kind == keys.INTRUDER else "id"] = parsed.id
    return wire.encode(msg_type, msg)


@pytest.fixture(scope="module")
def swarm(tmp_path_factory: pytest.TempPathFactory) -> Iterator[secure.SecureLocalSwarm]:
    with secure.SecureLocalSwarm(tmp_path_factory.mktemp("secure"), SWARM, N_AGENTS) as local:
        yield local


@pytest.fixture
def open_member(swarm: secure.SecureLocalSwarm) -> Iterator[Callable[..., zenoh.Session]]:
    """Open sessions as swarm members (``open_member("agent", 3)``); all closed after the test."""
    sessions: list[zenoh.Session] = []

    def opener(role: str, ident: int | None = None) -> zenoh.Session:
        session = transport.open_session(config_file=swarm.config_for(role, ident))
        sessions.append(session)
        return session

    yield opener
    for session in sessions:
        session.close()


def rogue_config(path: Path, endpoint: str, tls: dict[str, Any]) -> Path:
    """A client config dialling ``endpoint`` with the given ``transport/link/tls`` section."""
    config: dict[str, Any] = {
        "mode": "client",
        "connect": {"endpoints": [endpoint]},
        "scouting": {"multicast": {"enabled": False}},
        "transport": {"link": {"tls": tls}},
    }
    return secure.write_config(config, path)


def assert_cannot_open(config_file: Path) -> None:
    start = time.monotonic()
    with pytest.raises(zenoh.ZError):
        session = transport.open_session(config_file=config_file)
        session.close()
    # Refused at the handshake, not after a long timeout: a client fails fast and says so.
    assert time.monotonic() - start < 10.0


def subscribe(session: zenoh.Session, key: str) -> Collector:
    collector = Collector()
    transport.declare_subscriber(session, key, collector)
    return collector


def sentinel_after(session: zenoh.Session, collector: Collector, key: str, payload: bytes) -> None:
    """Put an allowed message on ``session`` and wait until it arrives, then a little more."""
    publisher = transport.declare_publisher(session, key)
    try:
        assert transport.wait_matching(publisher, TIMEOUT)
        publisher.put(payload)
        assert wait_for(lambda: collector.has(key, payload)), collector.keys()
    finally:
        publisher.undeclare()
    time.sleep(SETTLE)


# --- certificates ---------------------------------------------------------------------------


def test_common_names_follow_the_roles() -> None:
    assert certs.common_name("agent", 3) == "agent-3"
    assert certs.common_name("sim") == "sim"
    assert certs.common_name("recorder") == "recorder"
    assert certs.common_name("router") == "router"
    assert certs.common_name("router", 1) == "router-1"
    for role, ident in [("agent", None), ("sim", 1), ("pilot", None), ("agent", -1)]:
        with pytest.raises(certs.CertError):
            certs.common_name(role, ident)
    with pytest.raises(certs.CertError):
        certs.check_common_name("agent-03")


def test_ca_and_node_certificates_chain_and_carry_the_names_rustls_checks(tmp_path: Path) -> None:
    certs.init(tmp_path, "demo")
    agent = certs.issue(tmp_path, "agent", 3)
    router = certs.issue(tmp_path, "router", hosts=["198.18.1.1", "ground.example"])
    ca = x509.load_pem_x509_certificate((tmp_path / certs.CA_CERT).read_bytes())
    assert certs.ca_swarm(tmp_path) == "demo"
    for files in (agent, router):
        cert = x509.load_pem_x509_certificate(files.cert.read_bytes())
        cert.verify_directly_issued_by(ca)
        cn = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value
        assert cn == files.common_name
        usages = cert.extensions.get_extension_for_class(x509.ExtendedKeyUsage).value
        assert {ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH} <= set(usages)
        assert not cert.extensions.get_extension_for_class(x509.BasicConstraints).value.ca
    alt = certs.describe(router.cert)["alt_names"]
    assert {"router", "localhost", "ground.example", "127.0.0.1", "198.18.1.1"} <= set(alt)  # type: ignore[arg-type]
    assert certs.describe(agent.cert)["alt_names"] == ["agent-3"]


def test_private_keys_are_private_and_never_silently_replaced(tmp_path: Path) -> None:
    certs.init(tmp_path, "demo")
    files = certs.issue(tmp_path, "sim")
    assert (tmp_path / certs.CA_KEY).stat().st_mode & 0o777 == 0o600
    assert files.key.stat().st_mode & 0o777 == 0o600
    before = files.cert.read_bytes()
    with pytest.raises(certs.CertError):
        certs.issue(tmp_path, "sim")
    with pytest.raises(certs.CertError):
        certs.init(tmp_path, "demo")
    assert files.cert.read_bytes() == before
    certs.issue(tmp_path, "sim", force=True)
    assert files.cert.read_bytes() != before


def test_issuing_without_a_ca_says_what_to_run(tmp_path: Path) -> None:
    with pytest.raises(certs.CertError, match="certs init"):
        certs.issue(tmp_path, "agent", 0)


# --- who may connect ------------------------------------------------------------------------


def test_session_without_a_certificate_cannot_connect(swarm: secure.SecureLocalSwarm, tmp_path: Path) -> None:
    ca = str(swarm.certs_dir / certs.CA_CERT)
    assert_cannot_open(rogue_config(tmp_path / "nocert.json5", swarm.endpoint, {"root_ca_certificate": ca}))
    # Asking for mutual TLS without holding a certificate is refused by the client itself.
    no_files = {"root_ca_certificate": ca, "enable_mtls": True}
    assert_cannot_open(rogue_config(tmp_path / "mtls-nocert.json5", swarm.endpoint, no_files))


def test_plain_tcp_to_the_tls_port_cannot_connect(swarm: secure.SecureLocalSwarm, tmp_path: Path) -> None:
    assert swarm.port is not None
    plain = {
        "mode": "client",
        "connect": {"endpoints": [f"tcp/{swarm.host}:{swarm.port}"]},
        "scouting": {"multicast": {"enabled": False}},
    }
    assert_cannot_open(secure.write_config(plain, tmp_path / "tcp.json5"))


def test_certificate_of_another_ca_cannot_connect(swarm: secure.SecureLocalSwarm, tmp_path: Path) -> None:
    # A lookalike: same swarm name, same common name, but not signed by the swarm's CA.
    certs.init(tmp_path, SWARM)
    fake = certs.issue(tmp_path, "agent", 3)
    tls = {
        "root_ca_certificate": str(swarm.certs_dir / certs.CA_CERT),
        "enable_mtls": True,
        "connect_private_key": str(fake.key),
        "connect_certificate": str(fake.cert),
    }
    assert_cannot_open(rogue_config(tmp_path / "fake.json5", swarm.endpoint, tls))


def test_rogue_attempts_deliver_nothing_to_the_swarm(
    swarm: secure.SecureLocalSwarm, open_member: Callable[..., zenoh.Session], tmp_path: Path
) -> None:
    sim = open_member("sim")
    heard = subscribe(sim, keys.all_keys(SWARM))
    ca = str(swarm.certs_dir / certs.CA_CERT)
    for n, tls in enumerate(
        [{"root_ca_certificate": ca}, {"root_ca_certificate": ca, "verify_name_on_connect": False}]
    ):
        try:
            rogue = transport.open_session(
                config_file=rogue_config(tmp_path / f"r{n}.json5", swarm.endpoint, tls)
            )
        except zenoh.ZError:
            continue
        rogue.put(keys.cmd_key(SWARM, 0), valid_message(keys.cmd_key(SWARM, 0)))
        rogue.close()
        pytest.fail("a session without a certificate opened")
    agent = open_member("agent", 1)
    sentinel_after(agent, heard, keys.state_key(SWARM, 1), state(1))
    assert heard.keys() == [keys.state_key(SWARM, 1)]


def test_members_refuse_a_router_the_swarm_ca_did_not_sign(
    swarm: secure.SecureLocalSwarm, tmp_path: Path
) -> None:
    # The other way round: a fake router cannot collect an agent's link (and feed it commands).
    certs.init(tmp_path / "fake", SWARM)
    certs.issue(tmp_path / "fake", "router")
    port = transport.free_port()
    fake_router = secure.router_config(tmp_path / "fake", SWARM, N_AGENTS, listen=[f"tls/127.0.0.1:{port}"])
    session = zenoh.open(zenoh.Config.from_json5(secure.render(fake_router)))
    try:
        config = secure.session_config("agent", 0, swarm.certs_dir, [f"tls/127.0.0.1:{port}"])
        assert_cannot_open(secure.write_config(config, tmp_path / "agent0-to-fake.json5"))
    finally:
        session.close()


# --- what members may say -------------------------------------------------------------------


def test_agent_publishes_on_its_own_keys(open_member: Callable[..., zenoh.Session]) -> None:
    sim = open_member("sim")
    heard = subscribe(sim, keys.all_keys(SWARM))
    agent = open_member("agent", 3)
    for key in (keys.cmd_key(SWARM, 3), keys.diag_key(SWARM, 3)):
        agent.put(key, valid_message(key))
    sentinel_after(agent, heard, keys.state_key(SWARM, 3), state(3))
    assert sorted(heard.keys()) == sorted(
        [keys.cmd_key(SWARM, 3), keys.diag_key(SWARM, 3), keys.state_key(SWARM, 3)]
    )


def test_agent_cannot_publish_as_another_agent_or_as_the_sim(
    open_member: Callable[..., zenoh.Session],
) -> None:
    sim = open_member("sim")
    other = open_member("agent", 4)
    heard_by_sim = subscribe(sim, keys.all_keys(SWARM))
    heard_by_agent4 = subscribe(other, keys.all_keys(SWARM))
    agent3 = open_member("agent", 3)
    forged = [
        keys.state_key(SWARM, 4),
        keys.cmd_key(SWARM, 4),
        keys.diag_key(SWARM, 4),
        keys.telemetry_key(SWARM, 0),
        keys.telemetry_key(SWARM, 3),
        keys.clock_key(SWARM),
        keys.params_key(SWARM),
        keys.intruder_key(SWARM, 0),
        keys.sim_status_key(SWARM),
    ]
    for key in forged:
        agent3.put(key, valid_message(key))
        agent3.delete(key)
    sentinel_after(agent3, heard_by_sim, keys.state_key(SWARM, 3), state(3, seq=7))
    assert wait_for(lambda: heard_by_agent4.has(keys.state_key(SWARM, 3)))
    time.sleep(SETTLE)
    assert heard_by_sim.keys() == [keys.state_key(SWARM, 3)]
    assert heard_by_agent4.keys() == [keys.state_key(SWARM, 3)]


def test_agent_cannot_declare_another_agents_presence(open_member: Callable[..., zenoh.Session]) -> None:
    sim = open_member("sim")
    seen = Collector()
    transport.declare_liveliness_subscriber(sim, keys.alive_agent_keys(SWARM), seen)
    agent3 = open_member("agent", 3)
    forged = transport.declare_token(agent3, keys.alive_agent_key(SWARM, 4))
    forged_sim = transport.declare_token(agent3, keys.alive_sim_key(SWARM))
    own = transport.declare_token(agent3, keys.alive_agent_key(SWARM, 3))
    assert wait_for(lambda: seen.has(keys.alive_agent_key(SWARM, 3)))
    time.sleep(SETTLE)
    assert seen.keys() == [keys.alive_agent_key(SWARM, 3)]
    answered: set[str] = set()

    def queried() -> bool:
        replies = sim.liveliness().get(keys.alive_keys(SWARM), timeout=5.0)
        answered.update(str(r.ok.key_expr) for r in replies if r.ok is not None)
        return keys.alive_agent_key(SWARM, 3) in answered

    # On a loaded machine a query can go unanswered: it is asked again until the agent's own token
    # is heard, and no answer to any of the queries may name a forged one.
    assert wait_for(queried)
    assert sorted(answered) == [keys.alive_agent_key(SWARM, 3)]
    for token in (forged, forged_sim, own):
        token.undeclare()


def test_sim_publishes_telemetry_clock_params_and_intruders(
    open_member: Callable[..., zenoh.Session],
) -> None:
    agent = open_member("agent", 2)
    heard = subscribe(agent, keys.all_keys(SWARM))
    sim = open_member("sim")
    allowed = [
        keys.telemetry_key(SWARM, 2),
        keys.intruder_key(SWARM, 0),
        keys.params_key(SWARM),
        keys.sim_status_key(SWARM),
    ]
    for key in allowed:
        sim.put(key, valid_message(key))
    # The sim may not speak for an agent.
    sim.put(keys.cmd_key(SWARM, 2), valid_message(keys.cmd_key(SWARM, 2)))
    sentinel_after(sim, heard, keys.clock_key(SWARM), valid_message(keys.clock_key(SWARM)))
    assert sorted(heard.keys()) == sorted([*allowed, keys.clock_key(SWARM)])


def test_recorder_subscribes_but_cannot_publish(open_member: Callable[..., zenoh.Session]) -> None:
    recorder = open_member("recorder")
    recorded = subscribe(recorder, keys.all_keys(SWARM))
    sim = open_member("sim")
    heard_by_sim = subscribe(sim, keys.all_keys(SWARM))
    agent = open_member("agent", 0)
    heard_by_agent = subscribe(agent, keys.all_keys(SWARM))
    for key in (
        keys.clock_key(SWARM),
        keys.cmd_key(SWARM, 0),
        keys.state_key(SWARM, 0),
        keys.params_key(SWARM),
    ):
        recorder.put(key, valid_message(key))
    token = transport.declare_token(recorder, keys.alive_recorder_key(SWARM))
    # The recorder's puts and the sentinel go over different links: give the former time too.
    time.sleep(1.0)
    sentinel_after(agent, heard_by_sim, keys.state_key(SWARM, 0), state(0, seq=9))
    assert wait_for(lambda: recorded.has(keys.state_key(SWARM, 0), state(0, seq=9)))
    time.sleep(SETTLE)
    assert heard_by_sim.keys() == [keys.state_key(SWARM, 0)]
    # The agent hears its own sentinel (Zenoh hands a session's puts to its own subscribers
    # without the router) and nothing of the recorder's.
    assert heard_by_agent.keys() == [keys.state_key(SWARM, 0)]
    token.undeclare()


def test_viewer_subscribes_to_the_view_but_cannot_publish(open_member: Callable[..., zenoh.Session]) -> None:
    viewer = open_member("viewer")
    seen = subscribe(viewer, keys.view_keys(SWARM))
    sim = open_member("sim")
    heard_by_sim = subscribe(sim, keys.all_keys(SWARM))
    for key in (keys.metrics_key(SWARM), keys.clock_key(SWARM), keys.cmd_key(SWARM, 0)):
        viewer.put(key, valid_message(key))
    time.sleep(1.0)
    metrics = wire.encode("Metrics", {**wire.example("Metrics"), "tick": 99})
    sentinel_after(sim, seen, keys.metrics_key(SWARM), metrics)  # the sim's view reaches the viewer
    time.sleep(SETTLE)
    # The sim heard its own sentinel and nothing the viewer put.
    assert set(heard_by_sim.keys()) == {keys.metrics_key(SWARM)}
    assert not heard_by_sim.has(keys.metrics_key(SWARM), valid_message(keys.metrics_key(SWARM)))
    assert seen.has(keys.metrics_key(SWARM), metrics)


def config_replies(session: zenoh.Session) -> list[bytes]:
    """Every answer to a query of the run's setup (all queryables, no consolidation)."""
    replies = session.get(
        keys.config_key(SWARM),
        target=zenoh.QueryTarget.ALL,
        consolidation=zenoh.ConsolidationMode.NONE,
        timeout=3.0,
    )
    return sorted(r.ok.payload.to_bytes() for r in replies if r.ok is not None)


def test_only_the_sim_answers_the_setup_query(open_member: Callable[..., zenoh.Session]) -> None:
    sim = open_member("sim")
    sim.declare_queryable(keys.config_key(SWARM), lambda q: q.reply(keys.config_key(SWARM), b"from sim"))
    # An agent posing as the sim's setup service, to hand its peers another run.
    impostor = open_member("agent", 3)
    impostor.declare_queryable(keys.config_key(SWARM), lambda q: q.reply(keys.config_key(SWARM), b"forged"))
    # And one serving a key nobody serves.
    impostor.declare_queryable(keys.clock_key(SWARM), lambda q: q.reply(keys.clock_key(SWARM), b"forged"))
    agent = open_member("agent", 0)
    recorder = open_member("recorder")
    assert wait_for(lambda: config_replies(agent) == [b"from sim"], 10.0), config_replies(agent)
    assert config_replies(recorder) == [b"from sim"]
    replies = agent.get(keys.clock_key(SWARM), target=zenoh.QueryTarget.ALL, timeout=1.0)
    assert [r.ok for r in replies if r.ok is not None] == []


def test_certificate_outside_the_swarm_connects_but_hears_and_says_nothing(
    swarm: secure.SecureLocalSwarm, open_member: Callable[..., zenoh.Session], tmp_path: Path
) -> None:
    # Signed by the swarm CA, but not one of its members (the swarm has agents 0..4): the
    # default rule, deny, is all it gets. A retired drone's certificate is this case.
    stray_dir = tmp_path / "stray"
    shutil.copytree(swarm.certs_dir, stray_dir, ignore=shutil.ignore_patterns("zenoh"))
    certs.issue(stray_dir, "agent", 42)
    config = secure.session_config("agent", 42, stray_dir, [swarm.endpoint])
    stray = transport.open_session(config_file=secure.write_config(config, tmp_path / "agent42.json5"))
    try:
        overheard = subscribe(stray, keys.all_keys(SWARM))
        sim = open_member("sim")
        heard_by_sim = subscribe(sim, keys.all_keys(SWARM))
        stray.put(keys.state_key(SWARM, 42), state(42))
        stray.put(keys.cmd_key(SWARM, 0), valid_message(keys.cmd_key(SWARM, 0)))
        time.sleep(1.0)
        agent = open_member("agent", 1)
        sentinel_after(agent, heard_by_sim, keys.state_key(SWARM, 1), state(1, seq=3))
        assert heard_by_sim.keys() == [keys.state_key(SWARM, 1)]
        # It hears only its own puts, handed over inside its session: nothing from the swarm.
        assert set(overheard.keys()) <= {keys.state_key(SWARM, 42), keys.cmd_key(SWARM, 0)}
    finally:
        stray.close()


def test_members_cannot_subscribe_beyond_the_swarm(open_member: Callable[..., zenoh.Session]) -> None:
    # A subscription to everything (``**``) is not a subscription to the swarm: denied at the
    # router, so a session holding only that one hears nothing. (Within a session, Zenoh hands
    # each sample the router sends to every matching local subscriber.)
    nosy = open_member("agent", 0)
    everything = subscribe(nosy, "**")
    agent = open_member("agent", 1)
    clock = subscribe(agent, keys.clock_key(SWARM))
    sim = open_member("sim")
    sentinel_after(sim, clock, keys.clock_key(SWARM), valid_message(keys.clock_key(SWARM)))
    assert everything.keys() == []


# --- the access rules as data ---------------------------------------------------------------


def test_acl_denies_by_default_and_lists_every_member() -> None:
    acl = secure.acl_config("demo", 3)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects["members"] == ["agent-0", "agent-1", "agent-2", "sim", "recorder", "viewer"]
    assert subjects["agent-1"] == ["agent-1"] and subjects["routers"] == ["router"]
    rules = {r["id"]: r for r in acl["rules"]}
    assert rules["agent-1-publish"]["key_exprs"] == [
        "flockz/demo/agent/1/cmd",
        "flockz/demo/agent/1/state",
        "flockz/demo/agent/1/diag",
    ]
    assert rules["agent-1-publish"]["flows"] == ["ingress"]
    assert "recorder-publish" not in rules
    assert rules["recorder-token"]["key_exprs"] == ["flockz/demo/alive/recorder"]
    policy_rules = {p["id"]: p["rules"] for p in acl["policies"]}
    assert set(policy_rules["recorder"]) == {"recorder-token"}
    # The viewer (flockz live) may only listen: no rule of its own, not even a token.
    assert "viewer" not in policy_rules and not any(r.startswith("viewer-") for r in rules)
    assert rules["sim-publish"]["key_exprs"][-2:] == ["flockz/demo/view/scene", "flockz/demo/view/metrics"]
    # Every policy names rules and subjects that exist.
    for policy in acl["policies"]:
        assert set(policy["rules"]) <= set(rules) and set(policy["subjects"]) <= set(subjects)


def test_secure_configs_refuse_plain_endpoints(swarm: secure.SecureLocalSwarm) -> None:
    with pytest.raises(ValueError):
        secure.session_config("agent", 0, swarm.certs_dir, ["tcp/127.0.0.1:7447"])
    with pytest.raises(ValueError):
        secure.router_config(swarm.certs_dir, SWARM, N_AGENTS, listen=["tcp/0.0.0.0:7447"])
    with pytest.raises(ValueError):
        secure.write_config({}, "router.json")


# --- the shipped configurations -------------------------------------------------------------


def shipped_configs() -> list[Path]:
    return sorted(DEPLOY_ZENOH.rglob("*.json5"))


def test_deploy_kit_ships_plain_tls_and_mtls_configs() -> None:
    names = {str(p.relative_to(DEPLOY_ZENOH)) for p in shipped_configs()}
    assert {"plain/router.json5", "plain/client.json5", "tls/router.json5", "tls/client.json5"} <= names
    assert {"mtls/router.json5", "mtls/sim.json5", "mtls/recorder.json5", "mtls/agent-0.json5"} <= names


@pytest.mark.parametrize("path", shipped_configs(), ids=lambda p: str(p.relative_to(DEPLOY_ZENOH)))
def test_every_shipped_config_is_accepted_by_zenoh(path: Path) -> None:
    zenoh.Config.from_file(str(path))  # raises on unknown keys or wrong types


def test_shipped_mtls_configs_are_what_flockz_certs_configs_writes(tmp_path: Path) -> None:
    secure.write_deploy_examples(tmp_path)
    written = {p.name: p.read_text() for p in tmp_path.glob("*.json5")}
    shipped = {p.name: p.read_text() for p in (DEPLOY_ZENOH / "mtls").glob("*.json5")}
    assert written == shipped, "regenerate with: python -c 'from flockz.fleet import secure; " + (
        'secure.write_deploy_examples("deploy/zenoh/mtls")\''
    )


def localise(path: Path, out: Path, replacements: dict[str, str]) -> Path:
    """A copy of a shipped config with its paths and endpoints pointed at this test."""
    text = path.read_text()
    for old, new in replacements.items():
        text = text.replace(old, new)
    out.write_text(text)
    return out


def exchange(router_file: Path, publisher_file: Path, subscriber_file: Path, key: str) -> None:
    """Open the router and two clients from config files; one message must cross."""
    router = zenoh.open(zenoh.Config.from_file(str(router_file)))
    sessions: list[zenoh.Session] = []
    try:
        sub = transport.open_session(config_file=subscriber_file)
        sessions.append(sub)
        heard = subscribe(sub, key)
        pub = transport.open_session(config_file=publisher_file)
        sessions.append(pub)
        sentinel_after(pub, heard, key, state(0))
    finally:
        for session in sessions:
            session.close()
        router.close()


def test_shipped_plain_configs_work(tmp_path: Path) -> None:
    port = str(transport.free_port())
    swaps = {"0.0.0.0:7447": f"127.0.0.1:{port}", "flockz-router:7447": f"127.0.0.1:{port}"}
    router = localise(DEPLOY_ZENOH / "plain" / "router.json5", tmp_path / "router.json5", swaps)
    client = localise(DEPLOY_ZENOH / "plain" / "client.json5", tmp_path / "client.json5", swaps)
    exchange(router, client, client, keys.state_key("demo", 0))


@needs_processes
def test_flockz_up_runs_its_embedded_router_from_a_shipped_config(tmp_path: Path) -> None:
    port = str(transport.free_port())
    router = localise(DEPLOY_ZENOH / "plain" / "router.json5", tmp_path / "router.json5",
                      {"0.0.0.0:7447": f"0.0.0.0:{port}"})
    proc = cli(["up", "demo", "--agents", "3", "--duration", "5", "--router-config", str(router),
                "--out", str(tmp_path / "up"), "--no-status", "--no-figures"], cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr[-3000:]
    # The only router was the one the file made listen on that port: the children found it.
    assert "mean polarization P" in proc.stdout


def test_flockz_up_refuses_a_router_config_with_another_router(tmp_path: Path) -> None:
    config = DEPLOY_ZENOH / "plain" / "router.json5"
    proc = cli(["up", "demo", "--agents", "2", "--router-config", str(config), "--connect", "tcp/127.0.0.1:9",
                "--out", str(tmp_path / "up"), "--no-status"], cwd=tmp_path)
    assert proc.returncode != 0
    assert "--router-config configures the embedded router" in proc.stderr


def test_shipped_tls_configs_work_with_passwords_and_refuse_a_wrong_one(tmp_path: Path) -> None:
    certs.init(tmp_path, "demo")
    certs.issue(tmp_path, "router")
    users = tmp_path / "users.txt"
    shutil.copy(DEPLOY_ZENOH / "tls" / "users.txt.example", users)
    port = str(transport.free_port())
    swaps = {
        "/etc/flockz/certs": str(tmp_path),
        "/etc/flockz/users.txt": str(users),
        "0.0.0.0:7447": f"127.0.0.1:{port}",
        "flockz-router:7447": f"localhost:{port}",
    }
    router = localise(DEPLOY_ZENOH / "tls" / "router.json5", tmp_path / "router.json5", swaps)
    client = localise(DEPLOY_ZENOH / "tls" / "client.json5", tmp_path / "client.json5", swaps)
    exchange(router, client, client, keys.state_key("demo", 0))
    wrong = localise(client, tmp_path / "wrong.json5", {"CHANGE-ME-agent-0": "guess"})
    session = zenoh.open(zenoh.Config.from_file(str(router)))
    try:
        assert_cannot_open(wrong)
    finally:
        session.close()


def test_shipped_mtls_configs_work(tmp_path: Path) -> None:
    certs.init(tmp_path, "demo")
    certs.issue_swarm(tmp_path, secure.DEPLOY_AGENTS)
    port = str(transport.free_port())
    swaps = {
        "/etc/flockz/certs": str(tmp_path),
        "0.0.0.0:7447": f"127.0.0.1:{port}",
        "flockz-router:7447": f"localhost:{port}",
    }
    mtls = DEPLOY_ZENOH / "mtls"
    router = localise(mtls / "router.json5", tmp_path / "router.json5", swaps)
    agent = localise(mtls / "agent-0.json5", tmp_path / "agent-0.json5", swaps)
    recorder = localise(mtls / "recorder.json5", tmp_path / "recorder.json5", swaps)
    exchange(router, agent, recorder, keys.state_key("demo", 0))


# --- the commands ---------------------------------------------------------------------------


def fleet(*argv: str) -> int:
    import argparse

    parser = argparse.ArgumentParser(prog="flockz")
    commands_fleet.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(list(argv))
    return int(args.func(args))


def test_certs_commands_make_a_swarm_and_its_configs(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    pki = str(tmp_path / "pki")
    assert fleet("certs", "init", pki, "--swarm", "field") == 0
    assert fleet("certs", "issue", pki, "swarm", "--agents", "2", "--host", "198.18.1.1") == 0
    assert fleet("certs", "issue", pki, "agent", "7") == 0
    assert fleet("certs", "issue", pki, "agent", "7") == 1  # exists: refused, one line
    assert "exists" in capsys.readouterr().err
    assert fleet("certs", "configs", pki, "--agents", "2", "--connect", "tls/198.18.1.1:7447") == 0
    out = Path(pki) / "zenoh"
    assert {p.name for p in out.glob("*.json5")} == {
        "router.json5",
        "agent-0.json5",
        "agent-1.json5",
        "sim.json5",
        "recorder.json5",
        "viewer.json5",
    }
    for path in out.glob("*.json5"):
        zenoh.Config.from_file(str(path))
    assert fleet("certs", "show", str(Path(pki) / "router.pem")) == 0
    assert "198.18.1.1" in capsys.readouterr().out


@pytest.mark.parametrize("how", [signal.SIGTERM, signal.SIGKILL], ids=["stopped", "killed"])
def test_router_pair_over_mtls_keeps_members_connected_when_one_goes(tmp_path: Path, how: int) -> None:
    certs.init(tmp_path, SWARM)
    certs.issue_swarm(tmp_path, 2, routers=2)
    ports = [transport.free_port(), transport.free_port()]
    endpoints = [f"tls/127.0.0.1:{p}" for p in ports]
    common = ["--certs", str(tmp_path), "--agents", "2"]
    first = RouterProcess(*common, "--name", "router-0", "--listen", endpoints[0])
    second = RouterProcess(*common, "--name", "router-1", "--listen", endpoints[1], "--connect", endpoints[0])
    sessions: list[zenoh.Session] = []
    try:
        # The sim dials router-1 first, the agent router-0: traffic crosses the router link.
        sim = transport.open_session(
            config_file=secure.secure_session_config("sim", None, tmp_path, endpoints[::-1])
        )
        sessions.append(sim)
        heard = subscribe(sim, keys.all_states_key(SWARM))
        agent = transport.open_session(
            config_file=secure.secure_session_config("agent", 1, tmp_path, endpoints)
        )
        sessions.append(agent)
        publisher = transport.declare_publisher(agent, keys.state_key(SWARM, 1))
        assert transport.wait_matching(publisher, TIMEOUT)
        seq = 0

        def publish_for(seconds: float) -> None:
            nonlocal seq
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                seq += 1
                publisher.put(state(1, seq))
                time.sleep(0.02)

        publish_for(0.5)
        assert wait_for(lambda: len(heard.items) > 0)
        first.stop(how)
        lost_at = seq
        publish_for(3.0)
        # The agent moved to router-1: what it says after the failover reaches the sim.
        assert wait_for(lambda: any(p == state(1, seq) for _, p in heard.items), 10.0)
        after = [p for _, p in heard.items if int(re.search(rb'"seq":(\d+)', p).group(1)) > lost_at]  # type: ignore[union-attr]
        # At most a second's worth (50 messages) is lost while the link moves.
        assert len(after) >= (seq - lost_at) - 50, (len(after), seq - lost_at)
    finally:
        for session in sessions:
            session.close()
        first.stop()
        second.stop()


# --- the whole swarm under attack -----------------------------------------------------------
#
# A lockstep run is deterministic: the same scenario and seed give the same trajectories, bit
# for bit. So "the attack changed nothing" is checked exactly: a secure swarm flown while a
# rogue without a certificate keeps trying to join and a session holding agent 3's certificate
# forges agent 4's broadcasts and commands and the sim's telemetry, clock and params, must give
# the trajectories of a clean run. The same forger against an open swarm (plain TCP, no access
# rules) shows that the forgeries would have mattered.

SWARM_AGENTS = 4
FORGED_KEYS = ("cmd4", "state4", "telemetry0", "clock", "params")


def run_scenario() -> Any:
    from flockz.model.scenario import Scenario

    return Scenario.from_dict(
        {"name": "attacked", "preset": "paper-sim", "agents": SWARM_AGENTS, "duration": 10.0}
    )


class Forger:
    """Answers every clock tick it hears with forgeries for that tick, from its own thread."""

    def __init__(self, session: zenoh.Session, swarm: str, forge_clock: bool = True) -> None:
        self.session = session
        self.swarm = swarm
        self.forge_clock = forge_clock
        self.ticks: list[int] = []
        self.sent = 0
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._stop = threading.Event()
        # Remote clocks only: answering its own forged clocks would feed on itself.
        session.declare_subscriber(
            keys.clock_key(swarm), self._on_clock, allowed_origin=zenoh.Locality.REMOTE
        )
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_clock(self, sample: zenoh.Sample) -> None:
        try:
            msg = wire.decode("Clock", transport.payload_bytes(sample))
        except wire.WireError:
            return
        with self._lock:
            self.ticks.append(msg["tick"])
        self._wake.set()

    def _forgeries(self, tick: int) -> list[tuple[str, bytes]]:
        s = self.swarm
        t = tick * 0.5
        cmd = {
            **wire.example("Command"),
            "id": 4 % SWARM_AGENTS,
            "tick": tick,
            "t": t,
            "omega": 1.5,
            "v_cmd": 3.0,
        }
        state = {
            **wire.example("State"),
            "id": 1,
            "seq": 10**9 + tick,
            "tick": tick,
            "t": t,
            "pos": [50.0, 50.0, 5.0],
        }
        tel = {**wire.example("Telemetry"), "id": 0, "tick": tick, "t": t, "pos": [-40.0, 30.0, 2.0]}
        clock = {**wire.example("Clock"), "tick": tick + 1, "t": t + 0.5}
        params = {**wire.example("Params"), "tick": tick, "t": t, "values": {"g_ali": 2.0, "g_att": 0.0}}
        forged = [
            (keys.cmd_key(s, 4 % SWARM_AGENTS), wire.encode("Command", cmd)),
            (keys.state_key(s, 1), wire.encode("State", state)),
            (keys.telemetry_key(s, 0), wire.encode("Telemetry", tel)),
            (keys.params_key(s), wire.encode("Params", params)),
        ]
        if self.forge_clock:
            forged.append((keys.clock_key(s), wire.encode("Clock", clock)))
        return forged

    def _run(self) -> None:
        done = -1
        while not self._stop.is_set():
            self._wake.wait(0.1)
            self._wake.clear()
            with self._lock:
                pending = sorted(k for k in set(self.ticks) if k > done)
            for tick in pending:
                for key, data in self._forgeries(tick):
                    try:
                        self.session.put(key, data)
                    except zenoh.ZError:
                        return
                    self.sent += 1
                done = tick

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(TIMEOUT)


class Rogue:
    """Keeps trying to join without a certificate; counts the attempts (all must fail)."""

    def __init__(self, config_file: Path) -> None:
        self.config_file = config_file
        self.attempts = 0
        self.joined = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            self.attempts += 1
            try:
                session = transport.open_session(config_file=self.config_file)
            except zenoh.ZError:
                continue
            self.joined += 1
            session.put("flockz/attacked/clock", b"{}")
            session.close()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(TIMEOUT)


def _launcher() -> Any:
    try:
        from flockz.runtime import launcher
    except ImportError as exc:  # the distributed runtime is optional for the rest of this file
        pytest.skip(f"flockz.runtime.launcher is not importable: {exc}")
    return launcher


def fly(
    tmp_path: Path,
    swarm_name: str,
    *,
    secure_run: bool = False,
    attack: bool = False,
    forge_clock: bool = True,
    timeout: float = 120.0,
) -> tuple[Any, dict[str, int]]:
    """Fly the scenario (seed 11, lockstep, recorded) with the launcher, as `flockz up [--secure]`
    does; return the outcome and attack counters."""
    launcher = _launcher()
    spec = launcher.SwarmSpec(
        scenario=run_scenario(),
        workdir=tmp_path / swarm_name,
        seed=11,
        clock="lockstep",
        swarm=swarm_name,
        record=tmp_path / f"{swarm_name}.mcap",
        status=False,
        timeout=timeout,
        secure=secure_run,
    )
    counters: dict[str, int] = {}
    with launcher.Swarm(spec) as swarm:
        forger_session: zenoh.Session | None = None
        forger = rogue = None
        swarm.start()
        try:
            if attack:
                local = swarm.secure
                if local is not None:
                    # agent 3's certificate, in a second session (a compromised companion process)
                    config = secure.session_config("agent", 3, local.certs_dir, [local.endpoint])
                    forger_session = transport.open_session(
                        config_file=secure.write_config(config, tmp_path / "forger.json5")
                    )
                    ca = str(local.certs_dir / certs.CA_CERT)
                    rogue = Rogue(
                        rogue_config(tmp_path / "rogue.json5", local.endpoint, {"root_ca_certificate": ca})
                    )
                else:
                    forger_session = transport.open_session("client", connect=swarm.endpoints)
                forger = Forger(forger_session, swarm_name, forge_clock)
            outcome = swarm.wait()
        finally:
            if forger is not None:
                forger.stop()
                counters["forged"] = forger.sent
            if rogue is not None:
                rogue.stop()
                counters["rogue_attempts"], counters["rogue_joined"] = rogue.attempts, rogue.joined
            if forger_session is not None:
                forger_session.close()
    return outcome, counters


def same_trajectories(a: Any, b: Any) -> bool:
    import numpy as np

    return sorted(a.series) == sorted(b.series) and all(
        np.array_equal(a.series[name], b.series[name], equal_nan=True) for name in a.series
    )


@pytest.fixture(scope="module")
def clean_run(tmp_path_factory: pytest.TempPathFactory) -> Any:
    outcome, _ = fly(tmp_path_factory.mktemp("clean"), "attacked")
    assert outcome.code == 0, outcome.reason
    return outcome.result


@pytest.mark.slow
def test_attacked_secure_swarm_flies_the_clean_runs_trajectories(tmp_path: Path, clean_run: Any) -> None:
    outcome, counters = fly(tmp_path, "attacked", secure_run=True, attack=True)
    assert outcome.code == 0, outcome.reason
    assert counters["forged"] >= 5 * 10, counters  # it answered the sim's ticks all along
    assert counters["rogue_attempts"] >= 1 and counters["rogue_joined"] == 0, counters
    assert same_trajectories(outcome.result, clean_run)
    # Nothing forged reached the recorder either: every recorded message is the rightful sender's.
    recorded = mcaplog.summarize_log(tmp_path / "attacked.mcap")
    assert not recorded.truncated
    stats = json.loads(recorded.metadata["flockz.recorder"]["rejections"])
    assert stats == {}, stats


@pytest.mark.slow
def test_the_same_forgeries_change_an_open_swarm(tmp_path: Path, clean_run: Any) -> None:
    # The control: without mutual TLS and access rules the forger's messages are delivered and
    # the run flies differently, so the test above can tell. (Forged clock ticks are left out
    # here: they stall the lockstep until the timeout, which shows nothing sooner.)
    outcome, counters = fly(tmp_path, "attacked", attack=True, forge_clock=False, timeout=60.0)
    assert counters["forged"] > 0
    assert outcome.code != 0 or not same_trajectories(outcome.result, clean_run)
