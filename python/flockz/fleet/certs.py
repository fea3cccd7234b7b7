"""A swarm's certificate authority and the certificates of its nodes, for Zenoh's (mutual) TLS.

:func:`init` creates the swarm CA (``ca.pem``, public; ``ca.key``, kept off the drones);
:func:`issue` one node's key and certificate, ``<cn>.key`` and ``<cn>.pem``, with the common
names the access rules of :mod:`flockz.fleet.secure` match: ``agent-<i>``, ``sim``, ``recorder``,
``viewer``, ``router`` (or ``router-<k>``). Made with the ``cryptography`` library: ECDSA P-256 keys, both
server and client extended key usages (a router is both), subject alternative names for the hosts
clients dial, private keys written 0600 and never overwritten unless asked (``force``).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Final, Literal

from cryptography import x509
from cryptography.hazmat.primitives import hashes, serialization
from cryptography.hazmat.primitives.asymmetric import ec
from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

from flockz.bus import keys

Role = Literal["agent", "sim", "recorder", "viewer", "router"]
ROLES: Final[tuple[str, ...]] = ("agent", "sim", "recorder", "viewer", "router")
CA_CERT: Final = "ca.pem"
CA_KEY: Final = "ca.key"
ORGANIZATION: Final = "flockz"
#: Validity of the CA and of node certificates, in days.
CA_DAYS: Final = 3650
NODE_DAYS: Final = 825
# Routers are dialled by name or address; these are always in a router's certificate so that the
# local swarm and the tests connect to tls/localhost:PORT or tls/127.0.0.1:PORT.
_ROUTER_DEFAULT_HOSTS: Final = ("localhost", "127.0.0.1", "::1")
_CN_RE: Final = re.compile(r"agent-(0|[1-9][0-9]{0,17})|sim|recorder|viewer|router(-(0|[1-9][0-9]{0,5}))?")
# Backdating covers clocks of onboard computers that are a little behind the operator's.
_BACKDATE: Final = datetime.timedelta(hours=1)


class CertError(ValueError):
    """A certificate directory, role or name that cannot be used."""


@dataclass(frozen=True)
class NodeFiles:
    """Where one node's credentials are: its certificate, its key, and the swarm CA."""

    common_name: str
    cert: Path
    key: Path
    ca: Path


def common_name(role: str, ident: int | None = None) -> str:
    """The certificate common name of a node: ``agent-3``, ``sim``, ``recorder``, ``router[-k]``.

    Agents need an id; the sim, the recorder and the viewer take none; a router takes one only when the swarm
    has several and they need distinct files.
    """
    if role not in ROLES:
        raise CertError(f"unknown role {role!r}: one of {', '.join(ROLES)}")
    if ident is not None and (type(ident) is not int or ident < 0):
        raise CertError(f"invalid id {ident!r}: a non-negative int")
    if role == "agent":
        if ident is None:
            raise CertError("an agent certificate needs the agent's id")
        return f"agent-{ident}"
    if role == "router":
        return "router" if ident is None else f"router-{ident}"
    if ident is not None:
        raise CertError(f"role {role!r} takes no id")
    return role


def check_common_name(name: str) -> str:
    """Return ``name`` if it is a flockz node common name, else raise :class:`CertError`."""
    if not isinstance(name, str) or _CN_RE.fullmatch(name) is None:
        raise CertError(f"not a flockz node name: {name!r} (agent-<i>, sim, recorder, viewer, router[-<k>])")
    return name


def node_files(directory: str | Path, name: str) -> NodeFiles:
    """The paths of node ``name``'s files in ``directory`` (they need not exist yet)."""
    base = Path(directory)
    check_common_name(name)
    return NodeFiles(name, base / f"{name}.pem", base / f"{name}.key", base / CA_CERT)


def _now() -> datetime.datetime:
    return datetime.datetime.now(datetime.UTC)


def _write_private(path: Path, data: bytes, force: bool) -> None:
    if path.exists() and not force:
        raise CertError(f"{path} exists; pass force=True (--force) to replace it")
    # Created with 0600 from the start: the key is never readable by others, not even briefly.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "wb") as stream:
        stream.write(data)
    os.chmod(path, 0o600)


def _write_public(path: Path, data: bytes, force: bool) -> None:
    if path.exists() and not force:
        raise CertError(f"{path} exists; pass force=True (--force) to replace it")
    path.write_bytes(data)
    os.chmod(path, 0o644)


def _key_pem(key: ec.EllipticCurvePrivateKey) -> bytes:
    return key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )


def _cert_pem(cert: x509.Certificate) -> bytes:
    return cert.public_bytes(serialization.Encoding.PEM)


def init(directory: str | Path, swarm: str, *, days: int = CA_DAYS, force: bool = False) -> Path:
    """Create the CA of ``swarm`` in ``directory`` (made if missing); return the CA certificate path.

    Refuses to replace an existing CA unless ``force``: every certificate it signed would stop
    being trusted by nodes given the new one.
    """
    keys.check_swarm(swarm)
    base = Path(directory)
    base.mkdir(parents=True, exist_ok=True)
    key = ec.generate_private_key(ec.SECP256R1())
    name = x509.Name(
        [
            x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION),
            x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, swarm),
            x509.NameAttribute(NameOID.COMMON_NAME, f"flockz {swarm} CA"),
        ]
    )
    now = _now()
    public = key.public_key()
    cert = (
        x509.CertificateBuilder()
        .subject_name(name)
        .issuer_name(name)
        .public_key(public)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(now + datetime.timedelta(days=days))
        # path_length=0: the CA signs node certificates only, never another CA.
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=False,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
        .sign(key, hashes.SHA256())
    )
    ca_key = base / CA_KEY
    ca_cert = base / CA_CERT
    if not force:
        for path in (ca_key, ca_cert):
            if path.exists():
                raise CertError(f"{path} exists; pass force=True (--force) to make a new CA")
    _write_private(ca_key, _key_pem(key), force)
    _write_public(ca_cert, _cert_pem(cert), force)
    return ca_cert


def load_ca(directory: str | Path) -> tuple[x509.Certificate, ec.EllipticCurvePrivateKey]:
    """The CA certificate and key of a directory made by :func:`init`."""
    base = Path(directory)
    try:
        cert = x509.load_pem_x509_certificate((base / CA_CERT).read_bytes())
        key = serialization.load_pem_private_key((base / CA_KEY).read_bytes(), password=None)
    except FileNotFoundError as exc:
        raise CertError(f"no CA in {base} ({exc.filename} missing): run `flockz certs init` first") from None
    except ValueError as exc:
        raise CertError(f"unreadable CA in {base}: {exc}") from None
    if not isinstance(key, ec.EllipticCurvePrivateKey):
        raise CertError(f"{base / CA_KEY} is not an EC key")
    return cert, key


def ca_swarm(directory: str | Path) -> str:
    """The swarm a CA was made for (its organisational unit)."""
    cert = x509.load_pem_x509_certificate((Path(directory) / CA_CERT).read_bytes())
    units = cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
    if not units:
        raise CertError(f"{directory}: the CA names no swarm")
    return str(units[0].value)


def _general_names(hosts: Iterable[str]) -> list[x509.GeneralName]:
    names: list[x509.GeneralName] = []
    seen: set[str] = set()
    for host in hosts:
        if host in seen:
            continue
        seen.add(host)
        try:
            names.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            names.append(x509.DNSName(host))
    return names


def issue(
    directory: str | Path,
    role: str,
    ident: int | None = None,
    *,
    hosts: Sequence[str] = (),
    days: int = NODE_DAYS,
    force: bool = False,
) -> NodeFiles:
    """Create and sign the key and certificate of one node; return where they are.

    ``hosts`` are extra DNS names or IP addresses for the subject alternative names: for a
    router, every name or address its clients dial (``localhost`` and the loopback addresses
    are always included). The common name is in the SANs too, so a node can also be dialled by
    its name where DNS or /etc/hosts knows it.
    """
    name = common_name(role, ident)
    base = Path(directory)
    ca_cert, ca_key = load_ca(base)
    files = node_files(base, name)
    if not force:
        for path in (files.cert, files.key):
            if path.exists():
                raise CertError(f"{path} exists; pass force=True (--force) to replace it")
    key = ec.generate_private_key(ec.SECP256R1())
    swarm_units = ca_cert.subject.get_attributes_for_oid(NameOID.ORGANIZATIONAL_UNIT_NAME)
    subject = [x509.NameAttribute(NameOID.ORGANIZATION_NAME, ORGANIZATION)]
    if swarm_units:
        subject.append(x509.NameAttribute(NameOID.ORGANIZATIONAL_UNIT_NAME, str(swarm_units[0].value)))
    subject.append(x509.NameAttribute(NameOID.COMMON_NAME, name))
    all_hosts = [name, *(_ROUTER_DEFAULT_HOSTS if role == "router" else ()), *hosts]
    now = _now()
    not_after = min(now + datetime.timedelta(days=days), ca_cert.not_valid_after_utc)
    public = key.public_key()
    cert = (
        x509.CertificateBuilder()
        .subject_name(x509.Name(subject))
        .issuer_name(ca_cert.subject)
        .public_key(public)
        .serial_number(x509.random_serial_number())
        .not_valid_before(now - _BACKDATE)
        .not_valid_after(not_after)
        .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=False,
                crl_sign=False,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )
        .add_extension(
            x509.ExtendedKeyUsage([ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]),
            critical=False,
        )
        .add_extension(x509.SubjectAlternativeName(_general_names(all_hosts)), critical=False)
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(public), critical=False)
        .add_extension(
            x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), critical=False
        )
        .sign(ca_key, hashes.SHA256())
    )
    _write_private(files.key, _key_pem(key), force)
    _write_public(files.cert, _cert_pem(cert), force)
    return files


def issue_swarm(
    directory: str | Path,
    n_agents: int,
    *,
    routers: int = 1,
    router_hosts: Sequence[str] = (),
    force: bool = False,
) -> list[NodeFiles]:
    """Issue what a whole swarm needs: agents ``0..n_agents-1``, the sim, the recorder, routers.

    With ``routers == 1`` the router is called ``router``; with more, ``router-0``, ``router-1``...
    """
    issued = [issue(directory, "agent", i, force=force) for i in range(n_agents)]
    issued.append(issue(directory, "sim", force=force))
    issued.append(issue(directory, "recorder", force=force))
    issued.append(issue(directory, "viewer", force=force))
    if routers == 1:
        issued.append(issue(directory, "router", hosts=router_hosts, force=force))
    else:
        issued.extend(issue(directory, "router", k, hosts=router_hosts, force=force) for k in range(routers))
    return issued


def describe(path: str | Path) -> dict[str, object]:
    """Subject, issuer, SANs and validity of a certificate file, for ``flockz certs show``."""
    cert = x509.load_pem_x509_certificate(Path(path).read_bytes())
    try:
        sans = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        alt: list[str] = [str(v) for v in sans.get_values_for_type(x509.DNSName)]
        alt += [str(v) for v in sans.get_values_for_type(x509.IPAddress)]
    except x509.ExtensionNotFound:
        alt = []
    return {
        "subject": cert.subject.rfc4514_string(),
        "issuer": cert.issuer.rfc4514_string(),
        "alt_names": alt,
        "not_before": cert.not_valid_before_utc.isoformat(),
        "not_after": cert.not_valid_after_utc.isoformat(),
        "serial": format(cert.serial_number, "x"),
    }
