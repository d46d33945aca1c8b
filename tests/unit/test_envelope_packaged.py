"""The installed copy of the aircraft envelope (companion/envelopes/) equals the checkout's aircraft/ one."""

import json

from companion.envelope import aircraft_dir, load_envelope, packaged_envelope_path


def test_packaged_envelope_equals_the_aircraft_folder_one():
    repo = json.loads((aircraft_dir() / "skyweave_uav" / "envelope.json").read_text())
    packaged = json.loads(packaged_envelope_path("skyweave_uav").read_text())
    assert packaged == repo, "rerun `skyweave envelope` (it writes both) or copy aircraft/skyweave_uav/envelope.json"


def test_the_packaged_copy_loads():
    env = load_envelope(path=packaged_envelope_path("skyweave_uav"))
    assert 0 < env.stall_speed_mps < env.min_airspeed_mps < env.max_airspeed_mps
