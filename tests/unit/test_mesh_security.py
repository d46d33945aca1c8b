"""Pure parts of the mesh security: principals, ACL, config overlays, credential files, test
certificates, shipped templates (zenoh only parses configs here; no session is opened)."""

from __future__ import annotations

import ipaddress
import stat

import pytest
import zenoh

from companion.mesh import certs, security as S
from companion.mesh.keys import Keys
from companion.mesh.session import session_config

K = Keys("m7")


def _matches(expr: str, key: str) -> bool:
    return zenoh.KeyExpr(expr).intersects(zenoh.KeyExpr(key))


def _allowed_puts(acl: dict, principal: str) -> list[str]:
    rules = {r["id"]: r for r in acl["rules"]}
    subj = {s["id"] for s in acl["subjects"] if principal in s.get("usernames", [])}
    out = []
    for p in acl["policies"]:
        if set(p["subjects"]) & subj:
            for rid in p["rules"]:
                r = rules[rid]
                if r["permission"] == "allow" and "put" in r["messages"] and "ingress" in r["flows"]:
                    out += r["key_exprs"]
    return out


def test_principals_and_their_own_keys():
    assert S.principals([3, 1]) == ["launcher", "world", "muav", "uav3", "uav1"]
    assert S.principal_of("companion", 4) == "uav4" and S.principal_of("muav", 1) == "muav"
    with pytest.raises(ValueError):
        S.principals([1, 1])
    with pytest.raises(ValueError):
        S.own_keys(K, "uav0")
    with pytest.raises(ValueError):
        S.principal_of("pilot", 1)


def test_acl_each_uav_only_its_own_keys_only_muav_vfts_and_obstacles():
    acl = S.acl_config(K, [1, 2, 3])
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    every_put = {"uav1": [K.state(1), K.report(1), K.uav_done(1)], "uav2": [K.state(2), K.report(2), K.uav_done(2)],
                 "uav3": [K.state(3), K.report(3), K.uav_done(3)], "muav": [K.vfts, K.obstacle, K.muav_done],
                 "world": [K.echo(1), K.echo(2), K.world_done], "launcher": [K.tick]}
    for principal, own in every_put.items():
        allowed = _allowed_puts(acl, principal)
        for p2, keys in every_put.items():
            for key in keys:
                ok = any(_matches(e, key) for e in allowed)
                assert ok == (p2 == principal), (principal, key, allowed)
        # nothing outside the mission either
        assert not any(_matches(e, "skyweave/other/muav/vfts") for e in allowed)
    # subjects bind the user name to the certificate's common name
    subj = {s["id"]: s for s in acl["subjects"]}
    assert subj["uav2"] == {"id": "uav2", "usernames": ["uav2"], "cert_common_names": ["uav2"]}
    assert "cert_common_names" not in S.acl_config(K, [1], bind_cert_names=False)["subjects"][1]


def test_overlays_router_and_client_and_their_errors(tmp_path):
    ca, crt, key = (tmp_path / n for n in ("ca.pem", "c.pem", "c.key"))
    r = S.MeshSecurity(root_ca=ca, cert=crt, key=key, dictionary_file=tmp_path / "pw", acl={"enabled": True})
    o = r.overlay("router")
    assert o["transport/link/protocols"] == ["tls"]
    assert o["transport/link/tls/listen_certificate"] == str(crt) and o["transport/link/tls/enable_mtls"] is True
    assert o["transport/auth/usrpwd/dictionary_file"] == str(tmp_path / "pw") and o["access_control"]["enabled"]
    c = S.MeshSecurity(root_ca=ca, cert=crt, key=key, user="uav2", password="pw")
    o = c.overlay("client")
    assert o["transport/link/tls/connect_private_key"] == str(key)
    assert o["transport/auth/usrpwd/user"] == "uav2" and o["transport/link/tls/verify_name_on_connect"] is True
    for bad, mode in ((S.MeshSecurity(root_ca=ca, cert=crt), "client"),              # cert without key
                      (S.MeshSecurity(root_ca=ca), "client"),                        # mTLS without a cert
                      (S.MeshSecurity(root_ca=ca, mtls=False), "router"),            # router without cert
                      (S.MeshSecurity(root_ca=ca, cert=crt, key=key, user="u"), "client"),
                      (c, "satellite")):
        with pytest.raises(ValueError):
            bad.overlay(mode)
    # zenoh accepts every key of the overlays; tcp endpoints are refused with security
    session_config("client", connect=["tls/127.0.0.1:7447"], security=c)
    session_config("router", listen=["tls/127.0.0.1:7447"], security=S.MeshSecurity(root_ca=ca, cert=crt, key=key,
                   dictionary_file=tmp_path / "pw", acl=S.acl_config(K, [1, 2])))
    with pytest.raises(ValueError, match="tls"):
        session_config("client", connect=["tcp/127.0.0.1:7447"], security=c)


def test_passwords_dictionary_and_settings_files(tmp_path):
    pw = S.make_passwords(["a", "b"])
    assert len(set(pw.values())) == 2 and all(len(p) >= 32 and ":" not in p for p in pw.values())
    assert S.dictionary_text({"a": "x1", "b": "y2"}) == "a:x1\nb:y2\n"
    for bad in ({"a:b": "x"}, {"a": "x:y"}, {"a": ""}, {"a": "x\n"}):
        with pytest.raises(ValueError):
            S.dictionary_text(bad)
    ms = S.write_mission_security(tmp_path / "sec", "m7", [1, 2])
    assert set(ms.files) == {"launcher", "world", "muav", "uav1", "uav2"}
    for f in list(ms.files.values()) + [ms.router_file, tmp_path / "sec" / "passwords.txt", tmp_path / "sec" / "ca.key"]:
        assert stat.S_IMODE(f.stat().st_mode) == 0o600, f
    c = ms.client("uav2")
    assert c.user == "uav2" and c.cert.name == "uav2.pem" and c.root_ca.name == "ca.pem"
    lines = (tmp_path / "sec" / "passwords.txt").read_text().splitlines()
    assert f"uav2:{c.password}" in lines and len(lines) == 5
    r = S.MeshSecurity.from_file(ms.router_file)
    assert r.acl == S.acl_config(Keys("m7"), [1, 2]) and r.dictionary_file.name == "passwords.txt"
    bad = tmp_path / "bad.json"
    bad.write_text('{"root_ca": "nowhere.pem"}')
    with pytest.raises(ValueError, match="does not exist"):
        S.MeshSecurity.from_file(bad)
    bad.write_text('{"root_ca": "ca.pem", "colour": 1}')
    with pytest.raises(ValueError, match="unknown fields"):
        S.MeshSecurity.from_file(bad)


def test_test_certificates_chain_names_and_hosts(tmp_path):
    from cryptography import x509
    from cryptography.x509.oid import NameOID

    cs = certs.make_test_certs(tmp_path, ["muav", "uav2"], router_hosts=["localhost", "10.1.2.3"], valid_days=2)
    ca = x509.load_pem_x509_certificate(cs.ca.cert.read_bytes())
    for pair, cn in ((cs.router, "router"), (cs.clients["muav"], "muav"), (cs.clients["uav2"], "uav2")):
        c = x509.load_pem_x509_certificate(pair.cert.read_bytes())
        c.verify_directly_issued_by(ca)
        assert c.subject.get_attributes_for_oid(NameOID.COMMON_NAME)[0].value == cn
        assert stat.S_IMODE(pair.key.stat().st_mode) == 0o600
    san = x509.load_pem_x509_certificate(cs.router.cert.read_bytes()).extensions.get_extension_for_class(
        x509.SubjectAlternativeName).value
    assert san.get_values_for_type(x509.DNSName) == ["localhost"]
    assert san.get_values_for_type(x509.IPAddress) == [ipaddress.ip_address("10.1.2.3")]
    with pytest.raises(ValueError):
        certs.make_test_certs(tmp_path, ["router"])
    with pytest.raises(ValueError):
        certs.make_cert(cs.ca, tmp_path, "bad/name")
    with pytest.raises(ValueError):
        certs.make_cert(cs.ca, tmp_path, "srv", server=True)


def test_shipped_templates_are_current_and_parse():
    want = S.example_templates()
    shipped = {p.name: p.read_text() for p in S.TEMPLATE_DIR.glob("*.json5")}
    assert shipped == want, "regenerate: python -m companion.mesh.security --write-templates"
    for name, text in want.items():
        zenoh.Config.from_json5(text)           # every key is one zenoh 1.x knows
    assert '"default_permission": "deny"' in want["router.json5"] and "tls/0.0.0.0:7447" in want["router.json5"]
