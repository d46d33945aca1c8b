"""Issue 11 item 6: every event the companion, the MUAV and the runner emit comes from a typed
record of companion.events, and each record's JSON keys are the ones the run folders have always
carried (tests, summaries and old run folders read them)."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest

from companion import events as ev

ROOT = Path(__file__).resolve().parents[2]

#: The JSON keys (in order) of each event kind, as written before the records were typed.
DOCUMENTED_KEYS: dict[str, tuple[str, ...]] = {
    "collision": ("kind", "time_s", "obstacle", "uav_id", "distance_m"),
    "ground-impact": ("kind", "time_s", "uav_id", "altitude_m"),
    "reports-lost": ("kind", "time_s", "uav_id", "last_s"),
    "reports-restored": ("kind", "time_s", "uav_id", "silent_s"),
    "uav-dropped": ("kind", "time_s", "uav_id", "silent_s"),
    "reallocate": ("kind", "time_s", "uav_ids", "lost", "joined"),
    "vfeo-error": ("kind", "time_s", "error"),
    "vfeo": ("kind", "time_s", "obstacle", "predicted_eps_p_m", "vfeo_eps_p_m"),
    "vfeo-rejected": ("kind", "time_s", "obstacle", "predicted_eps_p_m", "vfeo_eps_p_m"),
    "uav-released": ("kind", "time_s", "uav_id", "authority"),
    "uav-engaged": ("kind", "time_s", "uav_id", "authority"),
    "track-unpublishable": ("kind", "time_s", "label", "error"),
    "autopilot-link-unsigned": ("kind", "time_s", "uav_id", "link"),
    "autopilot-link-lost": ("kind", "time_s", "uav_id", "last_rx_s"),
    "autopilot-link-restored": ("kind", "time_s", "uav_id", "lost_s"),
    "autopilot-mode": ("kind", "time_s", "uav_id", "mode", "armed"),
    "autopilot-armed": ("kind", "time_s", "uav_id", "armed"),
    "mode-request": ("kind", "time_s", "uav_id", "mode"),
    "guided-lost": ("kind", "time_s", "uav_id", "mode"),
    "guided-restored": ("kind", "time_s", "uav_id", "out_of_guided_s"),
    "muav-lost": ("kind", "time_s", "uav_id", "last_vft_s"),
    "muav-restored": ("kind", "time_s", "uav_id", "lost_s", "loitered"),
    "vft-hold-expired": ("kind", "time_s", "uav_id", "action"),
    "position-source": ("kind", "time_s", "uav_id", "message"),
    "stream-shortfall": ("kind", "time_s", "uav_id", "what"),
    "late-cycle": ("kind", "time_s", "uav_id", "state_sense_s", "wait_mesh_s", "guidance_s", "tick_age_s"),
    "avoid-start": ("kind", "time_s", "uav_id"),
    "avoid-end": ("kind", "time_s", "uav_id"),
    "labelfree-scan": ("kind", "time_s", "detections", "friend_gated", "track_gated", "births", "unused",
                       "confirmed", "unmatched_confirmed", "confirmed_ids", "matched_ids", "friend_confirmed",
                       "detect_cpu_ms", "association_cpu_ms", "lists", "lists_lost"),
}

#: Files whose events must all be typed records.
EMITTERS = ("companion/companion_proc.py", "companion/companion_failsafes.py", "companion/companion_cycle.py",
            "companion/muav.py", "sitl/mission/runner.py")

#: The one place a dict with a "kind" key may be built: the record builder's keyword relay for
#: the track stage's (already typed) TrackEvent.as_dict().
ALLOWED = {("sitl/mission/record.py", "event"),
           ("sitl/mission/profile.py", "profile_tree")}   # process-kind table rows, not events


def _sample(cls: type[ev.Event]) -> ev.Event:
    vals = {"time_s": 1.5}
    for f in dataclasses.fields(cls)[1:]:
        vals[f.name] = (1, 2) if "tuple" in str(f.type) else 3
    return cls(**vals)


def test_every_kind_documented_and_registered():
    assert set(ev.KINDS) == set(DOCUMENTED_KEYS)
    for kind, cls in ev.KINDS.items():
        assert cls.kind == kind


@pytest.mark.parametrize("kind", sorted(DOCUMENTED_KEYS))
def test_as_dict_keys_match_documented(kind):
    d = _sample(ev.KINDS[kind]).as_dict()
    assert tuple(d) == DOCUMENTED_KEYS[kind]
    assert d["kind"] == kind and d["time_s"] == 1.5


def test_as_dict_values_json_ready():
    d = ev.MuavRestored(2.0, 4, 0.7, True).as_dict()
    assert d == {"kind": "muav-restored", "time_s": 2.0, "uav_id": 4, "lost_s": 0.7, "loitered": True}
    assert ev.Reallocate(1.0, (1, 2), (3,), ()).as_dict()["uav_ids"] == [1, 2]


def _func_of(tree: ast.AST):
    """node -> name of the innermost enclosing function."""
    owner = {}
    for fn in ast.walk(tree):
        if isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            for n in ast.walk(fn):
                owner[n] = fn.name      # outer first, inner functions overwrite
    return owner


def _violations(path: Path, rel: str) -> list[str]:
    tree = ast.parse(path.read_text(), filename=rel)
    owner = _func_of(tree)
    bad = []
    for n in ast.walk(tree):
        if not isinstance(n, ast.Call) or not isinstance(n.func, ast.Attribute):
            continue
        # self.events.append({"kind": ...}) / events.append({...}): a raw-dict event
        if n.func.attr == "append" and n.args and isinstance(n.args[0], ast.Dict):
            keys = {k.value for k in n.args[0].keys if isinstance(k, ast.Constant)}
            if "kind" in keys and (rel, owner.get(n)) not in ALLOWED:
                bad.append(f"{rel}:{n.lineno}: raw-dict event")
        # builder.event("some-kind", t, ...): a kind spelled as a string instead of a record
        if n.func.attr == "event" and n.args and isinstance(n.args[0], (ast.Constant, ast.IfExp)):
            bad.append(f"{rel}:{n.lineno}: string-kind event")
    return bad


def test_no_raw_dict_events_in_companion_and_sitl():
    bad = []
    for top in ("companion", "sitl"):
        for p in sorted((ROOT / top).rglob("*.py")):
            bad += _violations(p, p.relative_to(ROOT).as_posix())
    assert not bad, "\n".join(bad)


def test_checker_catches_a_raw_dict(tmp_path):
    p = tmp_path / "x.py"
    p.write_text('def f(self, t):\n    self.events.append({"kind": "muav-lost", "time_s": t})\n'
                 '    builder.event("avoid-end", t, uav_id=1)\n')
    assert len(_violations(p, "x.py")) == 2


@pytest.mark.parametrize("rel", EMITTERS)
def test_emitted_records_are_event_classes(rel):
    """Every ``ev.X(...)`` an emitter builds is a registered Event class (so its kind is documented)."""
    tree = ast.parse((ROOT / rel).read_text())
    names = {n.attr for n in ast.walk(tree)
             if isinstance(n, ast.Attribute) and isinstance(n.value, ast.Name) and n.value.id == "ev"}
    assert names, rel
    for name in names:
        cls = getattr(ev, name)
        assert isinstance(cls, type) and issubclass(cls, ev.Event) and cls.kind in ev.KINDS, name
