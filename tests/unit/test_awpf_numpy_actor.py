"""The torch-free numpy export of the shipped AWPF actors equals the torch actor, is refused when
stale or corrupt, and is what the mission's follower uses by default."""

import shutil
import subprocess
import sys

import numpy as np
import pytest

from companion.awpf import numpy_actor as NA


def _inputs(rng, n):
    pos = rng.normal(0.0, 60.0, (n, 3)) + [100.0, 100.0, 80.0]
    vel = rng.normal(0.0, 8.0, (n, 3)) + [22.0, 6.0, 0.0]
    vft_now = pos + rng.normal(0.0, 8.0, (n, 3))
    lv = np.tile([24.0, 4.0, 0.5], (n, 1))
    return pos, vel, vft_now + 2.0 * lv, lv, vft_now


@pytest.mark.parametrize("name", ["paper", "fixedwing"])
def test_numpy_export_equals_the_torch_actor(name, rng):
    from companion.awpf.policy import load_policy

    tp, npol = load_policy(name), NA.load_numpy_policy(name)
    pos, vel, ahead, lv, now = _inputs(rng, 400)
    a = tp.command(pos, vel, ahead, lv, vft_now_enu_m=now)
    b = npol.command(pos, vel, ahead, lv, vft_now_enu_m=now)
    assert np.max(np.abs(a - b)) < 1e-4                      # m/s (float32 arithmetic in both)
    assert npol.lookahead_s == tp.lookahead_s and npol.control_period_s == tp.control_period_s
    assert npol.dynamics == tp.dynamics
    assert np.allclose(npol.command(pos[0], vel[0], ahead[0], lv[0], now[0]), b[0])


def test_numpy_constants_match_the_torch_networks():
    from companion.awpf import networks

    assert NA.REL_SCALE_M == networks.REL_SCALE_M and NA.FEATURES_PER_UAV == networks.FEATURES_PER_UAV


def test_loading_the_numpy_policy_does_not_import_torch():
    code = ("import sys; from companion.awpf.numpy_actor import load_numpy_policy; "
            "p = load_numpy_policy('fixedwing'); import numpy as np; "
            "p.act(np.zeros((2, 13), np.float32)); print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert out.stdout.strip() == "False"


def _copy_policies(tmp_path):
    d = tmp_path / "policies"
    shutil.copytree(NA.POLICY_DIR, d)
    return d


def test_stale_export_is_refused(tmp_path):
    import json

    d = _copy_policies(tmp_path)
    man = json.loads((d / "manifest.json").read_text())
    man["policies"]["fixedwing"]["sha256"] = "0" * 64            # as if the .pt had been re-shipped
    (d / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(NA.PolicyError, match="re-export"):
        NA.load_numpy_policy("fixedwing", d / "manifest.json")


def test_corrupt_missing_or_wrong_shaped_export_is_refused(tmp_path):
    d = _copy_policies(tmp_path)
    npz = d / "awpf_fixedwing.npz"
    npz.write_bytes(npz.read_bytes()[:1000])
    with pytest.raises(NA.PolicyError, match="corrupt"):
        NA.load_numpy_policy("fixedwing", d / "manifest.json")
    npz.unlink()
    with pytest.raises(NA.PolicyError, match="not found"):
        NA.load_numpy_policy("fixedwing", d / "manifest.json")
    with pytest.raises(NA.PolicyError, match="no policy"):
        NA.load_numpy_policy("nope", d / "manifest.json")
    # a layer of the wrong width
    src = NA.npz_path({"file": "awpf_paper.pt"}, d / "manifest.json")
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["w0"] = arrays["w0"][:, :5]
    bad = tmp_path / "bad.npz"
    np.savez(bad, **arrays)
    with pytest.raises(NA.PolicyError, match="layer 0"):
        NA.load_actor_npz(bad)


def test_mission_follower_uses_the_numpy_backend_by_default():
    import dataclasses

    from companion.scenario import load_scenario
    from sitl.mission.runner import make_follower

    scn = load_scenario("fixedwing")
    # the default follower is the analytic law since issue 15 item 4; `--follower policy` flies the actor
    assert scn.follower.kind == "deadbeat" and scn.follower.backend == "numpy"
    scn = scn.replace(follower=dataclasses.replace(scn.follower, kind="policy"))
    f_np = make_follower(scn)
    f_t = make_follower(scn.replace(follower=dataclasses.replace(scn.follower, backend="torch")))
    rng = np.random.default_rng(5)
    obs = rng.uniform(-0.2, 0.2, (5, 13)).astype(np.float32)
    assert np.max(np.abs(f_np.act_fn(obs) - f_t.act_fn(obs))) < 1e-4
    with pytest.raises(ValueError, match="follower.backend"):
        scn.replace(follower=dataclasses.replace(scn.follower, backend="onnx"))
