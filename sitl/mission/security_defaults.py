"""Secure-by-default choices of a mission (issue 13 item 1): which links are authenticated.

* MAVLink 2 signing between each companion and its autopilot: on unless ``--no-signing``
  (a logged warning says what that opens).
* Lockstep authentication (``sitl/clock.py`` version 2): on whenever signing is on, with a
  fresh per-run key ``RUN/keys/lockstep.key`` (0600) given to every SITL and lockstep companion.
* Mesh security (``--secure``: TLS + user/password + ACL, ``companion.mesh.security``): on when
  asked, and forced on whenever the router listens or the children connect anywhere but
  loopback; ``--no-secure`` keeps such a mesh open, with a logged warning. A loopback-only mesh
  stays open by default with a logged warning: any local process can then publish on it
  (docs/security.md, "Defaults").

Pure decisions (:func:`decide`) plus the key file writer; the launcher applies them.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path

from companion.signing import generate_key, write_key

_LOG = logging.getLogger("skyweave.mission.security")

#: File name of the per-run lockstep key in the key folder.
LOCKSTEP_KEY_NAME: str = "lockstep.key"
#: Hosts that count as loopback in an endpoint ``proto/host:port``.
LOOPBACK_HOSTS: frozenset[str] = frozenset({"127.0.0.1", "localhost", "::1", "[::1]"})


@dataclass(frozen=True)
class SecurityPlan:
    signing: bool
    lockstep_auth: bool
    mesh_secure: bool
    warnings: list[str] = field(default_factory=list)


def endpoint_host(endpoint: str) -> str:
    """Host part of a Zenoh endpoint ``proto/host:port`` (``tcp/10.0.0.1:7447`` -> ``10.0.0.1``)."""
    rest = endpoint.split("/", 1)[1] if "/" in endpoint else endpoint
    return rest.rsplit(":", 1)[0]


def is_loopback(endpoint: str) -> bool:
    h = endpoint_host(endpoint)
    return h in LOOPBACK_HOSTS or h.startswith("127.")


def to_tls(endpoint: str) -> str:
    """``tcp/h:p`` -> ``tls/h:p`` (the mesh-security endpoints); other protocols unchanged."""
    return "tls/" + endpoint[4:] if endpoint.startswith("tcp/") else endpoint


def decide(*, no_signing: bool, secure: bool, no_secure: bool, endpoints: list[str]) -> SecurityPlan:
    """What to authenticate, given the flags and every listen/connect endpoint of the mesh."""
    if secure and no_secure:
        raise ValueError("--secure and --no-secure contradict each other")
    warnings = []
    if no_signing:
        warnings.append("--no-signing: MAVLink links UNSIGNED and lockstep UNAUTHENTICATED: any local "
                        "process can arm, disarm or command an autopilot and step its physics")
    remote = [e for e in endpoints if not is_loopback(e)]
    mesh_secure = bool(secure)
    if remote and not secure:
        if no_secure:
            warnings.append(f"--no-secure: the mesh on {remote} is OPEN: any host that reaches it can publish "
                            f"states, VFTs and obstacle tracks")
        else:
            mesh_secure = True
    if not mesh_secure and not remote:
        warnings.append("mesh on loopback without --secure: any local process can publish on it "
                        "(states, VFTs, obstacle tracks); use --secure to authenticate it")
    return SecurityPlan(signing=not no_signing, lockstep_auth=not no_signing, mesh_secure=mesh_secure,
                        warnings=warnings)


def log_warnings(plan: SecurityPlan) -> None:
    for w in plan.warnings:
        _LOG.warning("%s", w)


def write_lockstep_key(key_dir: Path | str) -> Path:
    """A fresh 32-byte lockstep key ``key_dir/lockstep.key`` (hex, 0600), replacing an old one."""
    return write_key(Path(key_dir) / LOCKSTEP_KEY_NAME, generate_key(), overwrite=True)
