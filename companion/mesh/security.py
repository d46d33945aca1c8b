"""Mesh security for deployment (pure: no zenoh import): TLS endpoints, user/password
authentication and access control (ACL) of the Skyweave mesh.

Principals (one zenoh user each, one client certificate each)::

    launcher   clock/tick (+ its liveliness token)      the mission clock (the router when embedded)
    world      world/**                                 the world (SITL) / on aircraft: the radios' echo bridge
    muav       muav/**  (VFTS, OBSTACLES, DONE)          the MUAV: the only one that may publish VFTs and obstacles
    uav<id>    uav/<id>/**  (STATE, REPORTS, DONE)       the companion of UAV <id>: only under its own id

The router enforces (zenoh 1.x ``access_control``, ``default_permission: "deny"``):

* ingress ``put`` only on the principal's own keys (above) and ingress ``liveliness_token``
  only on its own ``alive/<role>/<id>``: a UAV cannot publish under another UAV's keys and
  nobody but the MUAV can publish VFTs or obstacle estimates;
* everyone (authenticated) may subscribe (``declare_subscriber``, liveliness subscribers and
  queries) to the mission's keys, and the router may deliver (egress ``put``,
  ``liveliness_token``, declarations) to everyone;
* anything else (other missions, other message kinds, unauthenticated sessions) is denied.

A subject is matched on the username of the zenoh ``usrpwd`` authentication and, with
``bind_cert_names`` (default on), also on the common name of the client's TLS certificate
(mTLS): a leaked password is not enough without that UAV's key, and the reverse.

Config keys are zenoh 1.x's (``transport/link/tls``: ``root_ca_certificate``,
``listen_private_key``, ``listen_certificate``, ``enable_mtls``, ``connect_private_key``,
``connect_certificate``, ``verify_name_on_connect``; ``transport/auth/usrpwd``: ``user``,
``password``, ``dictionary_file`` with one ``user:password`` line per user). The functions
here build them as ``{config path: value}`` overlays that
:func:`companion.mesh.session.session_config` inserts (``security=``), and as full JSON5
files for a stand-alone ``zenohd`` router and hand-started processes
(:func:`render_json5`; shipped examples in ``companion/mesh/templates/``).
"""

from __future__ import annotations

import json
import os
import secrets
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from companion.mesh import certs
from companion.mesh.keys import (  # noqa: F401
    FIXED_PRINCIPALS,
    Keys,
    check_uav_id,
    principals,
    uav_user,
)

#: Message kinds every authenticated session may send to the router (subscribing, liveliness
#: subscribers / queries) and the router may send to them (delivery).
SUBSCRIBE_MESSAGES: tuple[str, ...] = ("declare_subscriber", "declare_liveliness_subscriber", "liveliness_query")
DELIVER_MESSAGES: tuple[str, ...] = ("put", "liveliness_token", "declare_subscriber",
                                     "declare_liveliness_subscriber", "liveliness_query")
PASSWORD_BYTES: int = 24
TLS_PREFIX: str = "transport/link/tls/"
USRPWD_PREFIX: str = "transport/auth/usrpwd/"


def principal_of(role: str, ident: int) -> str:
    """The principal a mission process runs as (``companion`` ``ident`` -> ``uav<ident>``)."""
    if role == "companion":
        return uav_user(ident)
    if role in FIXED_PRINCIPALS:
        return role
    raise ValueError(f"no principal for role {role!r}")


def own_keys(keys: Keys, principal: str) -> tuple[list[str], list[str]]:
    """``(put key expressions, liveliness token key expressions)`` ``principal`` may publish."""
    if principal == "launcher":
        return [keys.tick], [keys.alive("launcher", "*")]
    if principal == "world":
        return [f"{keys.base}/world/**"], [keys.alive("world", "*")]
    if principal == "muav":
        return [f"{keys.base}/muav/**"], [keys.alive("muav", "*")]
    if principal.startswith("uav") and principal[3:].isdigit():
        u = check_uav_id(int(principal[3:]))
        return [f"{keys.base}/uav/{u}/**"], [keys.alive("companion", u)]
    raise ValueError(f"unknown principal {principal!r}")


def acl_config(keys: Keys, uav_ids: Iterable[int], *, bind_cert_names: bool = True) -> dict:
    """The router's ``access_control`` section (see the module docstring)."""
    names = principals(uav_ids)
    everything = [f"{keys.base}/**"]
    rules = [
        {"id": "subscribe", "permission": "allow", "flows": ["ingress"], "messages": list(SUBSCRIBE_MESSAGES),
         "key_exprs": everything},
        {"id": "deliver", "permission": "allow", "flows": ["egress"], "messages": list(DELIVER_MESSAGES),
         "key_exprs": everything},
    ]
    subjects = [{"id": "members", "usernames": list(names)}]
    policies = [{"id": "members", "rules": ["subscribe", "deliver"], "subjects": ["members"]}]
    for n in names:
        puts, tokens = own_keys(keys, n)
        rules.append({"id": f"put-{n}", "permission": "allow", "flows": ["ingress"], "messages": ["put"],
                      "key_exprs": puts})
        rules.append({"id": f"token-{n}", "permission": "allow", "flows": ["ingress"],
                      "messages": ["liveliness_token"], "key_exprs": tokens})
        subj = {"id": n, "usernames": [n]}
        if bind_cert_names:
            subj["cert_common_names"] = [n]
        subjects.append(subj)
        policies.append({"id": n, "rules": [f"put-{n}", f"token-{n}"], "subjects": [n]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


# ============================================================================ credentials
def make_passwords(names: Iterable[str]) -> dict[str, str]:
    """A fresh random password per name (CSPRNG, URL-safe, no ``:``)."""
    return {n: secrets.token_urlsafe(PASSWORD_BYTES) for n in names}


def dictionary_text(passwords: dict[str, str]) -> str:
    """The router's ``usrpwd`` dictionary file: one ``user:password`` line per user."""
    for u, p in passwords.items():
        for what, v in (("user", u), ("password", p)):
            if not v or any(c in v for c in ":\n\r") or v != v.strip():
                raise ValueError(f"{what} {v!r} must be non-empty, without ':' / newlines / outer blanks")
    return "".join(f"{u}:{p}\n" for u, p in passwords.items())


def write_private(path: Path, text: str) -> Path:
    """Write ``text`` to ``path`` readable by its owner only (0600)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)
    return path


# ============================================================================ per-process settings
@dataclass(frozen=True)
class MeshSecurity:
    """The security settings of one zenoh session (client or router).

    Client: ``user`` / ``password`` (usrpwd), ``root_ca`` (verifies the router), ``cert`` / ``key``
    (its own certificate for mTLS). Router: ``root_ca`` (verifies the clients' certificates when
    ``mtls``), ``cert`` / ``key`` (its server certificate), ``dictionary_file`` and ``acl``.
    Endpoints must then be ``tls/host:port`` (:func:`tls_endpoint`).
    """

    root_ca: Path
    cert: Path | None = None
    key: Path | None = None
    user: str | None = None
    password: str | None = None
    dictionary_file: Path | None = None
    acl: dict | None = None
    mtls: bool = True
    extra: dict = field(default_factory=dict)

    def overlay(self, mode: str) -> dict[str, object]:
        """``{zenoh config path: value}`` for a session in ``mode`` (router / client / peer)."""
        if mode not in ("router", "client", "peer"):
            raise ValueError(f"mode must be router, client or peer, got {mode!r}")
        out: dict[str, object] = {"transport/link/protocols": ["tls"],
                                  TLS_PREFIX + "root_ca_certificate": str(self.root_ca)}
        if (self.cert is None) != (self.key is None):
            raise ValueError("cert and key go together")
        if mode == "router":
            if self.cert is None:
                raise ValueError("a TLS router needs its certificate and key")
            out[TLS_PREFIX + "listen_certificate"] = str(self.cert)
            out[TLS_PREFIX + "listen_private_key"] = str(self.key)
            out[TLS_PREFIX + "enable_mtls"] = bool(self.mtls)
            if self.dictionary_file is not None:
                out[USRPWD_PREFIX + "dictionary_file"] = str(self.dictionary_file)
            if self.acl is not None:
                out["access_control"] = self.acl
        else:
            if self.mtls and self.cert is None:
                raise ValueError("mTLS needs the client's certificate and key")
            if self.cert is not None:
                out[TLS_PREFIX + "connect_certificate"] = str(self.cert)
                out[TLS_PREFIX + "connect_private_key"] = str(self.key)
            out[TLS_PREFIX + "enable_mtls"] = bool(self.mtls)
            out[TLS_PREFIX + "verify_name_on_connect"] = True
        if (self.user is None) != (self.password is None):
            raise ValueError("user and password go together")
        if self.user is not None:
            out[USRPWD_PREFIX + "user"] = self.user
            out[USRPWD_PREFIX + "password"] = self.password
        for k, v in self.extra.items():
            out[k] = v
        return out

    # --------------------------------------------------------------- files
    def to_file(self, path: Path) -> Path:
        """Write these settings as JSON (0600; paths relative to the file's folder when inside it)."""
        path = Path(path)
        base = path.parent.resolve()

        def rel(p):
            if p is None:
                return None
            p = Path(p).resolve()
            return str(p.relative_to(base)) if p.is_relative_to(base) else str(p)

        d = {"root_ca": rel(self.root_ca), "cert": rel(self.cert), "key": rel(self.key), "user": self.user,
             "password": self.password, "dictionary_file": rel(self.dictionary_file), "acl": self.acl,
             "mtls": self.mtls}
        return write_private(path, json.dumps({k: v for k, v in d.items() if v is not None}, indent=1))

    @classmethod
    def from_file(cls, path: Path) -> "MeshSecurity":
        """Settings written by :meth:`to_file` (ValueError naming the file if it is unusable)."""
        path = Path(path)
        try:
            d = json.loads(path.read_text())
        except (OSError, ValueError) as exc:
            raise ValueError(f"mesh security file {path}: {exc}") from exc
        if not isinstance(d, dict) or "root_ca" not in d:
            raise ValueError(f"mesh security file {path}: no root_ca")
        unknown = set(d) - {"root_ca", "cert", "key", "user", "password", "dictionary_file", "acl", "mtls"}
        if unknown:
            raise ValueError(f"mesh security file {path}: unknown fields {sorted(unknown)}")

        def p(name):
            v = d.get(name)
            if v is None:
                return None
            q = Path(v)
            q = q if q.is_absolute() else (path.parent / q).resolve()
            if not q.is_file():
                raise ValueError(f"mesh security file {path}: {name} {q} does not exist")
            return q

        return cls(root_ca=p("root_ca"), cert=p("cert"), key=p("key"), user=d.get("user"),
                   password=d.get("password"), dictionary_file=p("dictionary_file"), acl=d.get("acl"),
                   mtls=bool(d.get("mtls", True)))


def tls_endpoint(port: int, host: str = "127.0.0.1") -> str:
    """``tls/<host>:<port>``."""
    if not 1 <= int(port) <= 65535:
        raise ValueError(f"port {port} outside [1, 65535]")
    return f"tls/{host}:{int(port)}"


# ============================================================================ a mission's files
@dataclass(frozen=True)
class MissionSecurity:
    """What :func:`write_mission_security` made: the router's settings and a file per principal."""

    folder: Path
    router: MeshSecurity
    files: dict[str, Path]          #: principal -> its client settings file (MeshSecurity JSON)
    router_file: Path

    def client(self, principal: str) -> MeshSecurity:
        return MeshSecurity.from_file(self.files[principal])


def write_mission_security(folder: Path, mission: str, uav_ids: Iterable[int], *,
                           router_hosts=("localhost", "127.0.0.1"), bind_cert_names: bool = True,
                           valid_days: int | None = None) -> MissionSecurity:
    """Fresh test CA + certificates, passwords, the router's dictionary and ACL, and one client
    settings file ``<principal>.json`` per principal, all in ``folder`` (private files 0600)."""

    keys = Keys(mission)
    ids = list(uav_ids)
    names = principals(ids)
    folder = Path(folder)
    kw = {} if valid_days is None else {"valid_days": valid_days}
    cs = certs.make_test_certs(folder, names, router_hosts=router_hosts, **kw)
    pw = make_passwords(names)
    dic = write_private(folder / "passwords.txt", dictionary_text(pw))
    router = MeshSecurity(root_ca=cs.ca.cert, cert=cs.router.cert, key=cs.router.key, dictionary_file=dic,
                          acl=acl_config(keys, ids, bind_cert_names=bind_cert_names))
    router_file = router.to_file(folder / "router.json")
    files = {}
    for n in names:
        c = MeshSecurity(root_ca=cs.ca.cert, cert=cs.clients[n].cert, key=cs.clients[n].key, user=n, password=pw[n])
        files[n] = c.to_file(folder / f"{n}.json")
    return MissionSecurity(folder, router, files, router_file)


# ============================================================================ JSON5 for zenohd / by hand
def nested(overlay: dict[str, object]) -> dict:
    """``{"a/b/c": v}`` -> ``{"a": {"b": {"c": v}}}``."""
    out: dict = {}
    for path, v in overlay.items():
        d = out
        parts = path.split("/")
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = v
    return out


def render_json5(mode: str, security: MeshSecurity, *, listen=(), connect=(), lease_ms: int = 1000,
                 comment: str = "") -> str:
    """A complete zenoh JSON5 configuration (``zenohd -c FILE`` for a router,
    ``zenoh.Config.from_file`` for a client) equivalent to what
    :func:`companion.mesh.session.session_config` builds with ``security``."""
    cfg: dict = {"mode": mode}
    if listen:
        cfg["listen"] = {"endpoints": list(listen)}
    if connect:
        cfg["connect"] = {"endpoints": list(connect)}
    cfg["scouting"] = {"multicast": {"enabled": False}, "gossip": {"enabled": mode != "client"}}
    ov = nested(security.overlay(mode))
    tr = ov.setdefault("transport", {})
    tr.setdefault("link", {})["tx"] = {"lease": int(lease_ms), "keep_alive": 4}
    cfg.update(ov)
    head = "".join(f"// {line}\n" for line in comment.splitlines())
    return head + json.dumps(cfg, indent=2) + "\n"


# ============================================================================ shipped templates
TEMPLATE_DIR: Path = Path(__file__).resolve().parent / "templates"
#: Where the templates expect the files on an aircraft / the ground router (edit to taste).
TEMPLATE_ETC: str = "/etc/skyweave/mesh"
TEMPLATE_MISSION: str = "m0"
TEMPLATE_UAVS: tuple[int, ...] = (1, 2, 3, 4, 5)
TEMPLATE_ROUTER_HOST: str = "10.0.0.1"
TEMPLATE_PORT: int = 7447


def example_templates() -> dict[str, str]:
    """The JSON5 files shipped in ``companion/mesh/templates/`` (regenerate with
    ``python -m companion.mesh.security --write-templates``): a ``zenohd`` router for mission
    ``m0`` with UAVs 1-5 and one client file per principal kind. Passwords are placeholders."""
    etc = Path(TEMPLATE_ETC)
    keys = Keys(TEMPLATE_MISSION)
    ep_listen = tls_endpoint(TEMPLATE_PORT, "0.0.0.0")
    ep = tls_endpoint(TEMPLATE_PORT, TEMPLATE_ROUTER_HOST)
    router = MeshSecurity(root_ca=etc / "ca.pem", cert=etc / "router.pem", key=etc / "router.key",
                          dictionary_file=etc / "passwords.txt", acl=acl_config(keys, TEMPLATE_UAVS))
    head = ("Skyweave mesh: {what}. Generated by companion.mesh.security.example_templates()\n"
            "(mission {m!r}, UAVs {u}); make certificates with scripts/make_test_certs.py and\n"
            "see docs/security.md (mesh security: TLS, authentication, access control).\n")
    out = {"router.json5": render_json5("router", router, listen=[ep_listen], comment=head.format(
        what="zenohd router (zenohd -c router.json5)", m=TEMPLATE_MISSION, u=list(TEMPLATE_UAVS)))}
    for name, what in (("uav2", "companion of UAV 2 (one file per UAV: user, certificate)"),
                       ("muav", "MUAV process"), ("world", "world / echo bridge"), ("launcher", "mission clock")):
        c = MeshSecurity(root_ca=etc / "ca.pem", cert=etc / f"{name}.pem", key=etc / f"{name}.key", user=name,
                         password="CHANGE-ME-" + name)
        out[f"client-{name}.json5"] = render_json5("client", c, connect=[ep], comment=head.format(
            what=what, m=TEMPLATE_MISSION, u=list(TEMPLATE_UAVS)))
    return out


def main(argv: list[str] | None = None) -> int:
    """``python -m companion.mesh.security``: write a mission's security folder (certificates,
    passwords, router + per-principal settings and JSON5 files), or regenerate the templates."""
    import argparse

    ap = argparse.ArgumentParser(prog="python -m companion.mesh.security", description=main.__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, help="folder for the mission's security files")
    ap.add_argument("--mission", default="m0", help="mission name (default %(default)s)")
    ap.add_argument("--uavs", type=int, nargs="+", default=[1, 2, 3, 4, 5], metavar="ID")
    ap.add_argument("--host", action="append", default=[], metavar="NAME_OR_IP",
                    help="router host name / IP for its certificate and the clients' endpoint (repeatable)")
    ap.add_argument("--port", type=int, default=TEMPLATE_PORT)
    ap.add_argument("--write-templates", action="store_true", help="regenerate companion/mesh/templates/*.json5")
    a = ap.parse_args(argv)
    if a.write_templates:
        TEMPLATE_DIR.mkdir(exist_ok=True)
        for name, text in example_templates().items():
            (TEMPLATE_DIR / name).write_text(text)
            print(TEMPLATE_DIR / name)
        return 0
    if a.out is None:
        ap.error("--out is required (or --write-templates)")
    hosts = a.host or ["localhost", "127.0.0.1"]
    ms = write_mission_security(a.out, a.mission, a.uavs, router_hosts=hosts)
    (a.out / "router.json5").write_text(render_json5("router", ms.router, listen=[tls_endpoint(a.port, "0.0.0.0")]))
    for n, f in ms.files.items():
        write_private(a.out / f"client-{n}.json5",
                      render_json5("client", MeshSecurity.from_file(f), connect=[tls_endpoint(a.port, hosts[0])]))
    print(f"wrote {a.out}: ca/router/<principal> certificates, passwords.txt, router.json(5), "
          f"<principal>.json and client-<principal>.json5 for {', '.join(ms.files)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
