"""Secure-by-default decisions of a mission (sitl/mission/security_defaults.py, issue 13 item 1)."""

from __future__ import annotations

import pytest

from sitl.mission.security_defaults import decide, is_loopback, to_tls


def test_defaults_sign_and_authenticate_lockstep_loopback_open_with_warning():
    p = decide(no_signing=False, secure=False, no_secure=False, endpoints=["tcp/127.0.0.1:7447"])
    assert p.signing and p.lockstep_auth and not p.mesh_secure
    assert any("any local process can publish" in w for w in p.warnings)


def test_non_loopback_forces_secure_unless_no_secure():
    eps = ["tcp/10.199.0.1:17447"]
    assert decide(no_signing=False, secure=False, no_secure=False, endpoints=eps).mesh_secure
    p = decide(no_signing=False, secure=False, no_secure=True, endpoints=eps)
    assert not p.mesh_secure and any("OPEN" in w for w in p.warnings)
    assert decide(no_signing=False, secure=False, no_secure=False, endpoints=["tcp/0.0.0.0:1"]).mesh_secure
    with pytest.raises(ValueError):
        decide(no_signing=False, secure=True, no_secure=True, endpoints=eps)


def test_no_signing_warns_and_turns_both_off():
    p = decide(no_signing=True, secure=True, no_secure=False, endpoints=["tcp/127.0.0.1:1"])
    assert not p.signing and not p.lockstep_auth and p.mesh_secure
    assert any("UNSIGNED" in w for w in p.warnings)


def test_endpoint_helpers():
    assert is_loopback("tcp/127.0.0.1:7447") and is_loopback("tls/localhost:1") and not is_loopback("tcp/10.0.0.1:1")
    assert to_tls("tcp/10.0.0.1:7447") == "tls/10.0.0.1:7447" and to_tls("tls/h:1") == "tls/h:1"
