"""Campaign spec (TOML) -> validated :class:`Campaign` with its points and runs (pure).

::

    [campaign]
    name = "faults"                 # folder name, plots, docs
    scenario = "fixedwing"          # shipped scenario name, or a TOML path (relative to the spec)
    design = "sweeps"               # "grid" | "sweeps" | "random"
    seeds = 5                       # 0..4, or a list [0, 7, 9]; every point flies every seed
    samples = 20                    # random design: number of points
    sample_seed = 0                 # random design: seed of the point draws (companion.seeds "campaign")

    [mission]                       # launcher options of every mission (all optional)
    model = "jsbsim"                # or "kinematic"
    duration_s = 400.0              # --duration (default: the scenario's)
    uavs = 5                        # --uavs
    dt_s = 0.5                      # --dt
    allow_unobservable = false
    stop_on_uav_loss = false
    timeout_s = 1800.0              # wall seconds a mission may take before it is stopped

    [[param]]                       # one swept field (dotted path into the scenario, sitl.campaign.patch)
    path = "links.zenoh.all.loss_prob"
    values = [0.0, 0.1]             # or range = [start, stop, step] (stop included)
    baseline = 0.0                  # sweeps: the value equal to the base scenario (shares its point)
    label = "Zenoh loss probability"
    # random design instead: uniform = [lo, hi] | integers = [lo, hi] | choice = [a, b, ...]

Designs: ``grid`` = the cartesian product of every param's values; ``sweeps`` = one-factor-at-a-time:
one baseline point (the base scenario) plus, per param, one point per value other than its
``baseline``; ``random`` = ``samples`` points, each param drawn independently.
Every problem raises :class:`companion.usage.UsageError` naming the spec field
(``param[1].range``), or, for a point the scenario validator refuses, the scenario field and the point.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from companion import seeds as seed_streams
from companion.scenario import SCENARIO_DIR, scenario_from_dict
from companion.usage import UsageError
from sitl.campaign.patch import apply_overrides, parse_path

DESIGNS = ("grid", "sweeps", "random")
MODELS = ("jsbsim", "kinematic")
#: the most points x seeds one spec may expand to (a typo guard, not a hard engine limit)
MAX_RUNS: int = 100_000
DEFAULT_TIMEOUT_S: float = 1800.0

_CAMPAIGN_KEYS = {"name", "description", "scenario", "design", "seeds", "samples", "sample_seed"}
_MISSION_KEYS = {"model", "duration_s", "uavs", "dt_s", "allow_unobservable", "stop_on_uav_loss", "timeout_s"}
_PARAM_KEYS = {"path", "values", "range", "baseline", "label", "uniform", "integers", "choice"}


@dataclass(frozen=True)
class Param:
    path: str
    label: str
    values: tuple = ()              #: grid / sweeps
    baseline: Any = None            #: sweeps: the value equal to the base scenario (None: none)
    dist: tuple | None = None       #: random: ("uniform" | "integers" | "choice", args)


@dataclass(frozen=True)
class MissionOptions:
    model: str = "jsbsim"
    duration_s: float | None = None
    uavs: int | None = None
    dt_s: float | None = None
    allow_unobservable: bool = False
    stop_on_uav_loss: bool = False
    timeout_s: float = DEFAULT_TIMEOUT_S


@dataclass(frozen=True)
class Point:
    """One scenario variant: ``params`` (path -> value) over the base scenario."""

    index: int
    point_id: str                   #: "p003-1a2b3c4d": index + hash of (base, mission options, params)
    params: dict
    sweep: str | None = None        #: sweeps design: the param path this point varies (None: baseline)


@dataclass(frozen=True)
class Run:
    point: Point
    seed: int

    @property
    def run_id(self) -> str:
        return f"{self.point.point_id}-s{self.seed}"


@dataclass(frozen=True)
class Campaign:
    name: str
    description: str
    design: str
    scenario: str                   #: as written in the spec
    base: dict = field(repr=False)  #: the base scenario's TOML document
    mission: MissionOptions = MissionOptions()
    params: tuple = ()
    seeds: tuple = ()
    points: tuple = ()

    @property
    def runs(self) -> list[Run]:
        """Seed-major: every point's first seed, then every point's second, ... (a campaign stopped
        early has the same number of seeds at every point, give or take one)."""
        return [Run(p, s) for s in self.seeds for p in self.points]


def _need(cond: bool, fld: str, problem: str) -> None:
    if not cond:
        raise UsageError(fld, problem)


def _table(d: Any, fld: str, allowed: set[str]) -> dict:
    _need(isinstance(d, dict), fld, "must be a table")
    unknown = sorted(set(d) - allowed)
    _need(not unknown, f"{fld}.{unknown[0]}" if unknown else fld, f"unknown key (known: {', '.join(sorted(allowed))})")
    return d


def _is_num(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def expand_range(r: Any, fld: str) -> tuple:
    """``[start, stop, step]`` -> the values ``start, start + step, ..., stop`` (stop included when it
    lies on the grid to 1e-9 of a step); rounded to 12 significant decimals so ``0.1 * 3`` is ``0.3``."""
    _need(isinstance(r, list) and len(r) == 3 and all(_is_num(x) for x in r), fld,
          "must be [start, stop, step] (finite numbers)")
    start, stop, step = (float(x) for x in r)
    _need(step > 0 and stop >= start, fld, f"needs step > 0 and stop >= start, got {r}")
    n = int(math.floor((stop - start) / step + 1e-9)) + 1
    _need(n <= MAX_RUNS, fld, f"expands to {n} values (at most {MAX_RUNS})")
    vals = [round(start + i * step, 12) for i in range(n)]
    if all(isinstance(x, int) for x in r):
        vals = [int(v) for v in vals]
    return tuple(vals)


def _param(d: Any, i: int, design: str) -> Param:
    fld = f"param[{i}]"
    d = _table(d, fld, _PARAM_KEYS)
    _need("path" in d, f"{fld}.path", "required")
    try:
        parse_path(d["path"])
    except ValueError as exc:
        raise UsageError(f"{fld}.path", str(exc)) from None
    label = d.get("label", d["path"])
    _need(isinstance(label, str), f"{fld}.label", "must be a string")
    if design == "random":
        kinds = [k for k in ("uniform", "integers", "choice") if k in d]
        _need(len(kinds) == 1, fld, "a random design needs exactly one of uniform / integers / choice")
        _need("values" not in d and "range" not in d, f"{fld}.values", "not used by a random design")
        k, a = kinds[0], d[kinds[0]]
        if k == "choice":
            _need(isinstance(a, list) and len(a) >= 1, f"{fld}.choice", "must be a non-empty list")
        else:
            _need(isinstance(a, list) and len(a) == 2 and all(_is_num(x) for x in a) and a[0] <= a[1],
                  f"{fld}.{k}", "must be [lo, hi] with lo <= hi")
            _need(k != "integers" or all(isinstance(x, int) for x in a), f"{fld}.integers", "bounds must be integers")
        return Param(d["path"], label, dist=(k, tuple(a)))
    _need(("values" in d) != ("range" in d), fld, "needs exactly one of values / range")
    for k in ("uniform", "integers", "choice"):
        _need(k not in d, f"{fld}.{k}", f"only for a random design (this one is {design!r})")
    if "values" in d:
        vals = d["values"]
        _need(isinstance(vals, list) and len(vals) >= 1, f"{fld}.values", "must be a non-empty list")
        vals = tuple(vals)
    else:
        vals = expand_range(d["range"], f"{fld}.range")
    _need(len({json.dumps(v, sort_keys=True) for v in vals}) == len(vals), f"{fld}.values", "has duplicates")
    baseline = d.get("baseline")
    _need(baseline is None or design == "sweeps", f"{fld}.baseline", "only for a sweeps design")
    return Param(d["path"], label, vals, baseline)


def _seeds(v: Any) -> tuple[int, ...]:
    if isinstance(v, int) and not isinstance(v, bool):
        _need(1 <= v <= MAX_RUNS, "campaign.seeds", f"a count must be 1..{MAX_RUNS}, got {v}")
        return tuple(range(v))
    _need(isinstance(v, list) and len(v) >= 1 and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                                                      for s in v),
          "campaign.seeds", "must be a count N (seeds 0..N-1) or a non-empty list of integers >= 0")
    _need(len(set(v)) == len(v), "campaign.seeds", "has duplicates")
    return tuple(v)


def _mission(d: Any) -> MissionOptions:
    d = _table(d, "mission", _MISSION_KEYS)
    m = MissionOptions()
    kw = {}
    if "model" in d:
        _need(d["model"] in MODELS, "mission.model", f"must be one of {', '.join(MODELS)}, got {d['model']!r}")
        kw["model"] = d["model"]
    for k in ("duration_s", "dt_s", "timeout_s"):
        if k in d:
            _need(_is_num(d[k]) and d[k] > 0, f"mission.{k}", f"must be a number > 0, got {d[k]!r}")
            kw[k] = float(d[k])
    if "uavs" in d:
        _need(isinstance(d["uavs"], int) and not isinstance(d["uavs"], bool) and d["uavs"] >= 1, "mission.uavs",
              f"must be an integer >= 1, got {d['uavs']!r}")
        kw["uavs"] = d["uavs"]
    for k in ("allow_unobservable", "stop_on_uav_loss"):
        if k in d:
            _need(isinstance(d[k], bool), f"mission.{k}", "must be true or false")
            kw[k] = d[k]
    return MissionOptions(**{**m.__dict__, **kw})


def _draw(rng, dist: tuple) -> Any:
    kind, a = dist
    if kind == "uniform":
        return float(rng.uniform(a[0], a[1]))
    if kind == "integers":
        return int(rng.integers(a[0], a[1] + 1))
    return a[int(rng.integers(0, len(a)))]


def point_params(design: str, params: tuple, samples: int = 0, sample_seed: int = 0) -> list[tuple[dict, str | None]]:
    """The points of a design as ``(params dict, sweep path or None)``, in a fixed order."""
    if design == "grid":
        return [({p.path: v for p, v in zip(params, combo)}, None)
                for combo in itertools.product(*(p.values for p in params))]
    if design == "sweeps":
        out: list[tuple[dict, str | None]] = [({}, None)]
        for p in params:
            out += [({p.path: v}, p.path) for v in p.values if p.baseline is None or v != p.baseline]
        return out
    rng = seed_streams.stream(sample_seed, "campaign")
    return [({p.path: _draw(rng, p.dist) for p in params}, None) for _ in range(samples)]


def point_id(index: int, scenario: str, mission: MissionOptions, params: dict) -> str:
    """``p<index>-<8 hex>``: the hash covers the base scenario, the mission options and the params, so a
    changed spec never resumes from the run folders of another point."""
    key = json.dumps({"scenario": scenario, "mission": mission.__dict__, "params": params}, sort_keys=True)
    return f"p{index:03d}-{hashlib.sha256(key.encode()).hexdigest()[:8]}"


def _base_scenario(name: Any, spec_dir: Path) -> dict:
    _need(isinstance(name, str) and name != "", "campaign.scenario", "must be a scenario name or TOML path")
    p = Path(name)
    if not p.suffix:
        p = SCENARIO_DIR / f"{name}.toml"
    elif not p.is_absolute():
        p = spec_dir / p
    _need(p.is_file(), "campaign.scenario", f"{name!r} not found (shipped name or TOML path relative to the spec)")
    try:
        return tomllib.loads(p.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UsageError("campaign.scenario", f"cannot read {p}: {exc}") from None


def scenario_doc(c: Campaign, point: Point) -> dict:
    """The point's scenario TOML document (base + its params)."""
    return apply_overrides(c.base, point.params)


def parse_spec(data: dict, spec_dir: Path = Path("."), duration_s: float | None = None) -> Campaign:
    """Validate a spec document (``tomllib`` output) and expand its points; every point's scenario is
    validated by :func:`companion.scenario.scenario_from_dict` before anything runs. ``duration_s``
    (``--duration``) replaces ``mission.duration_s``."""
    _table(data, "spec", {"campaign", "mission", "param"})
    _need("campaign" in data, "campaign", "required table")
    c = _table(data["campaign"], "campaign", _CAMPAIGN_KEYS)
    name = c.get("name")
    _need(isinstance(name, str) and name.replace("-", "").replace("_", "").isalnum(), "campaign.name",
          "required: letters, digits, - and _")
    design = c.get("design", "grid")
    _need(design in DESIGNS, "campaign.design", f"must be one of {', '.join(DESIGNS)}, got {design!r}")
    mission = _mission(data.get("mission", {}))
    if duration_s is not None:
        _need(_is_num(duration_s) and duration_s > 0, "--duration", f"must be a number > 0, got {duration_s}")
        mission = MissionOptions(**{**mission.__dict__, "duration_s": float(duration_s)})
    raw = data.get("param", [])
    _need(isinstance(raw, list), "param", "must be an array of tables [[param]]")
    params = tuple(_param(p, i, design) for i, p in enumerate(raw))
    paths = [p.path for p in params]
    _need(len(set(paths)) == len(paths), "param", "a path appears twice")
    samples = c.get("samples", 0)
    sample_seed = c.get("sample_seed", 0)
    if design == "random":
        _need(isinstance(samples, int) and 1 <= samples <= MAX_RUNS, "campaign.samples", f"must be 1..{MAX_RUNS}")
        _need(isinstance(sample_seed, int) and sample_seed >= 0, "campaign.sample_seed", "must be an integer >= 0")
        _need(bool(params), "param", "a random design needs at least one [[param]]")
    else:
        _need("samples" not in c and "sample_seed" not in c, "campaign.samples", "only for a random design")
    seeds = _seeds(c.get("seeds", 1))
    scen = c.get("scenario", "fixedwing")
    base = _base_scenario(scen, spec_dir)
    plist = point_params(design, params, samples, sample_seed)
    _need(len(plist) * len(seeds) <= MAX_RUNS, "campaign", f"{len(plist) * len(seeds)} missions (at most {MAX_RUNS})")
    points = tuple(Point(i, point_id(i, scen, mission, pp), pp, sw) for i, (pp, sw) in enumerate(plist))
    camp = Campaign(name, str(c.get("description", "")), design, scen, base, mission, params, seeds, points)
    for pt in points:
        try:
            scenario_from_dict(scenario_doc(camp, pt))
        except ValueError as exc:
            err = UsageError.from_value_error(exc)
            shown = ", ".join(f"{k}={v!r}" for k, v in sorted(pt.params.items())) or "base scenario"
            raise UsageError(err.field, f"{err.problem} (point {pt.point_id}: {shown})") from None
    return camp


def load_spec(path: str | Path, duration_s: float | None = None) -> Campaign:
    """Read and validate a spec file (:class:`UsageError` ``spec`` when it cannot be read)."""
    p = Path(path)
    _need(p.is_file(), "spec", f"{str(path)!r} not found")
    try:
        data = tomllib.loads(p.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise UsageError("spec", f"cannot read {p}: {' '.join(str(exc).split())}") from None
    return parse_spec(data, p.resolve().parent, duration_s)
