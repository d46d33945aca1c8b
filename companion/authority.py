"""Authority of the companion over its autopilot (issue 12 item 1): who may fly the aircraft.

Pure state machine, no I/O: one :class:`AuthorityObservation` per companion cycle in, one
:class:`AuthorityOutput` out. Diagram and rules: ``docs/authority.md``.

States (:class:`AuthorityState`):

* ``standby``   - waiting for an explicit engage; never commands, never requests a mode.
* ``engaged``   - the companion has authority. It commands (``may_command``) only while the
  autopilot reports the companion's mode (GUIDED / OFFBOARD, from the dialect) AND armed; until
  the autopilot is there it requests that mode (``request_mode``, at most every
  ``mode_request_interval_s``; PX4: only after ``prestream_min_s`` of pre-streamed setpoints).
* ``suspended`` - the autopilot fell back to its own setpoint-timeout mode while the companion's
  link was lost / its setpoints starved, and ``retake_after_timeout`` allows a retake: the
  companion requests its mode back when the link is up (no commanding setpoints meanwhile; PX4:
  the pre-stream only); back in the mode -> ``engaged``.
* ``released``  - authority given up: no setpoints, no mode request, ever, until an explicit engage.

Rules (each in :meth:`Authority.step`, in this order):

1. disarmed while engaged / suspended -> released;
2. a disengage request -> released;
3. a mode change the companion did not request -> released (pilot, GCS, any autopilot failsafe),
   except the autopilot's own setpoint-timeout fallback (``dialect.fallback_modes``) seen while or
   after (``fallback_grace_s``) the link was lost / the setpoints starved, or reported as such: that
   one -> suspended if ``retake_after_timeout`` and fewer than ``max_retakes`` retakes in the last
   ``retake_window_s``, else released;
4. engaged but not in the wanted mode for ``engage_timeout_s``, or suspended for
   ``max_suspended_s`` -> released (no wait is unbounded);
5. an engage request in standby / released -> engaged, unless refused (not armed, not airborne:
   altitude below ``min_engage_alt_m`` or airspeed below ``min_engage_airspeed_mps``, no heartbeat,
   link lost); a refusal is a :class:`Refusal` with a reason string.

What counts as an observation (the autopilot component's HEARTBEAT only) is the link's business.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

from companion.dialect import AutopilotDialect, ardupilot

__all__ = ["AuthorityState", "EngageSource", "AuthorityConfig", "AuthorityObservation", "AuthorityOutput",
           "Transition", "Refusal", "Authority", "RcSwitch"]

_EPS = 1e-9


class AuthorityState(str, enum.Enum):
    STANDBY = "standby"
    ENGAGED = "engaged"
    SUSPENDED = "suspended"
    RELEASED = "released"


class EngageSource(str, enum.Enum):
    """Where an engage / disengage request came from."""

    COMMAND = "command"             #: COMMAND_LONG MAV_CMD_USER_1 to the companion (param1 1 / 0)
    PARAMETER = "parameter"         #: PARAM_SET of the companion's engage parameter (1 / 0)
    RC = "rc"                       #: RC_CHANNELS: the configured channel crossed its threshold
    MISSION_START = "mission-start"  #: SITL: the mission started (launcher)
    OPERATOR = "operator"           #: companion's own CLI / API


@dataclass(frozen=True)
class AuthorityConfig:
    """Every threshold of the authority machine, units in the names. :meth:`sitl` / :meth:`hardware`
    are the two profiles (they differ in ``retake_after_timeout`` only)."""

    #: engaging needs at least this altitude above ground / home (m) ...
    min_engage_alt_m: float = 20.0
    #: ... and this airspeed (m/s): "airborne"
    min_engage_airspeed_mps: float = 10.0
    #: retake the autopilot's own setpoint-timeout fallback after a link loss (SITL true, hardware false)
    retake_after_timeout: bool = True
    #: at most this many retakes per ``retake_window_s``; the next fallback releases
    max_retakes: int = 3
    retake_window_s: float = 60.0
    #: re-send the mode request at most this often (s)
    mode_request_interval_s: float = 1.0
    #: engaged but the autopilot not in the wanted mode this long -> released (s)
    engage_timeout_s: float = 5.0
    #: suspended this long without getting the mode back -> released (s)
    max_suspended_s: float = 20.0
    #: a mode the companion requested counts as its own this long after the request (s)
    own_request_valid_s: float = 5.0
    #: a fallback-mode change up to this long after the link / setpoints came back still counts as
    #: the timeout fallback (its HEARTBEAT arrives when the link is back) (s)
    fallback_grace_s: float = 2.0
    #: RC engage switch: channel 1..18 (None: no RC engage), engage at >= rc_engage_us after having
    #: been <= rc_release_us (an edge; a switch already high at start does not engage), disengage at
    #: <= rc_release_us (PWM, us)
    rc_channel: int | None = None
    rc_engage_us: int = 1800
    rc_release_us: int = 1200

    def __post_init__(self) -> None:
        for k in ("min_engage_alt_m", "min_engage_airspeed_mps", "retake_window_s", "mode_request_interval_s",
                  "engage_timeout_s", "max_suspended_s", "own_request_valid_s", "fallback_grace_s"):
            v = getattr(self, k)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
                raise ValueError(f"{k}: must be a finite number >= 0, got {v!r}")
        if isinstance(self.max_retakes, bool) or not isinstance(self.max_retakes, int) or self.max_retakes < 0:
            raise ValueError(f"max_retakes: must be an integer >= 0, got {self.max_retakes!r}")
        if self.rc_channel is not None and not (isinstance(self.rc_channel, int) and 1 <= self.rc_channel <= 18):
            raise ValueError(f"rc_channel: must be 1..18 or None, got {self.rc_channel!r}")
        if not self.rc_release_us < self.rc_engage_us:
            raise ValueError(f"rc_release_us: must be below rc_engage_us ({self.rc_release_us} >= {self.rc_engage_us})")

    @classmethod
    def sitl(cls, **kw) -> "AuthorityConfig":
        """SITL profile: the guided-timeout fallback after a link loss is retaken."""
        return cls(**{"retake_after_timeout": True, **kw})

    @classmethod
    def hardware(cls, **kw) -> "AuthorityConfig":
        """Hardware profile: never retaken (a fallback releases)."""
        return cls(**{"retake_after_timeout": False, **kw})


@dataclass(frozen=True)
class AuthorityObservation:
    """What the companion knows at ``time_s`` (s, mission / link time), once per cycle.

    ``mode``: the autopilot's mode name (``AutopilotDialect.mode_name`` of the autopilot
    component's last HEARTBEAT; None: none yet). ``armed``: its MAV_MODE_FLAG_SAFETY_ARMED.
    ``alt_agl_m``: altitude above ground or home (GLOBAL_POSITION_INT.relative_alt, m; None:
    unknown). ``airspeed_mps``: VFR_HUD.airspeed (None: unknown). ``link_lost``: no message from the
    autopilot for the companion's timeout. ``setpoints_starved``: the companion sent no setpoint for
    longer than the autopilot's setpoint timeout. ``fallback_reported``: the autopilot announced its
    setpoint timeout (STATUSTEXT). ``engage`` / ``disengage``: requests received since the last
    observation. ``rc_channels_us``: RC_CHANNELS chan1..chanN raw (us; None: no new message).
    ``hold_mode``: the companion itself wants the autopilot in this mode instead of its own (e.g.
    ``"LOITER"`` while the VFT hold expired; None: its own mode). ``sent_mode_requests``: modes the
    companion requested elsewhere since the last observation (counted as its own).
    """

    time_s: float
    mode: str | None
    armed: bool
    alt_agl_m: float | None = None
    airspeed_mps: float | None = None
    link_lost: bool = False
    setpoints_starved: bool = False
    fallback_reported: bool = False
    engage: tuple[EngageSource, ...] = ()
    disengage: tuple[EngageSource, ...] = ()
    rc_channels_us: tuple[int, ...] | None = None
    hold_mode: str | None = None
    sent_mode_requests: tuple[str, ...] = ()


@dataclass(frozen=True)
class Transition:
    """One state change: time (s), from, to, cause (a sentence for the log, the record and the plot)."""

    time_s: float
    from_state: AuthorityState
    to_state: AuthorityState
    cause: str

    def to_record(self) -> dict:
        return {"kind": "authority", "time_s": self.time_s, "from": self.from_state.value,
                "to": self.to_state.value, "cause": self.cause}


@dataclass(frozen=True)
class Refusal:
    """An engage request that was refused: time (s), its source, why."""

    time_s: float
    source: EngageSource
    reason: str

    def to_record(self) -> dict:
        return {"kind": "engage-refused", "time_s": self.time_s, "source": self.source.value, "reason": self.reason}


@dataclass(frozen=True)
class AuthorityOutput:
    """``may_command``: send setpoints this cycle (engaged, in the companion's mode, armed).
    ``prestream``: send setpoints although not commanding (PX4: the stream that must precede the
    OFFBOARD switch; the autopilot does not fly them before the switch). ``request_mode``: mode
    name to request now (DO_SET_MODE via ``dialect.mode_request``), or None."""

    state: AuthorityState
    may_command: bool
    prestream: bool
    request_mode: str | None
    transitions: tuple[Transition, ...] = ()
    refusals: tuple[Refusal, ...] = ()


class RcSwitch:
    """Edge detector of the RC engage switch (hysteresis ``rc_release_us`` < ``rc_engage_us``)."""

    def __init__(self, channel: int | None, engage_us: int, release_us: int) -> None:
        self.channel, self.engage_us, self.release_us = channel, engage_us, release_us
        self.high: bool | None = None       #: None: no reading yet / between the thresholds at start

    def update(self, channels_us: tuple[int, ...] | None) -> str | None:
        """``"engage"`` on a low -> high edge, ``"disengage"`` on high -> low, else None.
        Missing channels and 0 / 65535 (MAVLink "unused") are no reading."""
        if self.channel is None or channels_us is None or len(channels_us) < self.channel:
            return None
        v = int(channels_us[self.channel - 1])
        if v <= 0 or v >= 65535:
            return None
        if v >= self.engage_us:
            edge = "engage" if self.high is False else None
            self.high = True
            return edge
        if v <= self.release_us:
            edge = "disengage" if self.high is True else None
            self.high = False
            return edge
        return None


@dataclass
class _Memory:
    mode: str | None = None
    own: dict[str, float] = field(default_factory=dict)     # mode -> time the companion requested it
    loss_t: float = -math.inf                               # last time link lost / setpoints starved
    pending_since: float | None = None                      # not in the wanted mode since
    prestream_since: float | None = None
    last_request_t: float = -math.inf
    suspended_since: float | None = None
    retakes: list[float] = field(default_factory=list)


class Authority:
    """The state machine. ``Authority(AuthorityConfig.sitl(), dialect("ardupilot"))``, then
    :meth:`step` once per cycle; :attr:`history` holds every transition, :attr:`refused` every refusal."""

    def __init__(self, config: AuthorityConfig | None = None, dialect: AutopilotDialect | None = None) -> None:
        self.config = config or AuthorityConfig()
        self.dialect = dialect or ardupilot()
        self.state = AuthorityState.STANDBY
        self.history: list[Transition] = []
        self.refused: list[Refusal] = []
        self._m = _Memory()
        self._rc = RcSwitch(self.config.rc_channel, self.config.rc_engage_us, self.config.rc_release_us)
        self._t = -math.inf

    # ------------------------------------------------------------------ helpers
    def _go(self, t: float, to: AuthorityState, cause: str, out: list[Transition]) -> None:
        if to == self.state:
            return
        tr = Transition(t, self.state, to, cause)
        self.state = to
        out.append(tr)
        self.history.append(tr)
        m = self._m
        m.prestream_since = None
        m.suspended_since = t if to == AuthorityState.SUSPENDED else None
        if to == AuthorityState.ENGAGED:
            m.pending_since = None
        if to == AuthorityState.RELEASED:
            m.own.clear()

    def engage_refusal(self, obs: AuthorityObservation) -> str | None:
        """Why an engage request would be refused now (None: it would be accepted)."""
        c, why = self.config, []
        if obs.mode is None:
            why.append("no HEARTBEAT from the autopilot yet")
        if obs.link_lost:
            why.append("link to the autopilot lost")
        if not obs.armed:
            why.append("autopilot not armed")
        if obs.alt_agl_m is None or not math.isfinite(obs.alt_agl_m):
            why.append("not airborne: altitude unknown")
        elif obs.alt_agl_m < c.min_engage_alt_m:
            why.append(f"not airborne: altitude {obs.alt_agl_m:.1f} m < {c.min_engage_alt_m:.1f} m")
        if obs.airspeed_mps is None or not math.isfinite(obs.airspeed_mps):
            why.append("not airborne: airspeed unknown")
        elif obs.airspeed_mps < c.min_engage_airspeed_mps:
            why.append(f"not airborne: airspeed {obs.airspeed_mps:.1f} m/s < {c.min_engage_airspeed_mps:.1f} m/s")
        return "; ".join(why) if why else None

    def _retakes_in_window(self, t: float) -> int:
        w = self.config.retake_window_s
        self._m.retakes = [r for r in self._m.retakes if t - r < w - _EPS]
        return len(self._m.retakes)

    # ------------------------------------------------------------------ the cycle
    def step(self, obs: AuthorityObservation) -> AuthorityOutput:
        """Advance to ``obs.time_s`` (must not go back) and decide this cycle's authority."""
        t = float(obs.time_s)
        if not math.isfinite(t) or t < self._t - _EPS:
            raise ValueError(f"time_s: must be finite and not decrease ({self._t} -> {obs.time_s})")
        self._t = t
        c, d, m, S = self.config, self.dialect, self._m, AuthorityState
        trans: list[Transition] = []
        refs: list[Refusal] = []
        start = self.state

        for name in obs.sent_mode_requests:
            m.own[name] = t
        m.own = {k: v for k, v in m.own.items() if t - v <= c.own_request_valid_s + _EPS}
        lossy = obs.link_lost or obs.setpoints_starved
        if lossy:
            m.loss_t = t
        changed = obs.mode is not None and obs.mode != m.mode
        if obs.mode is not None:
            m.mode = obs.mode
        engage, disengage = list(obs.engage), list(obs.disengage)
        edge = self._rc.update(obs.rc_channels_us)
        if edge == "engage":
            engage.append(EngageSource.RC)
        elif edge == "disengage":
            disengage.append(EngageSource.RC)

        active = (S.ENGAGED, S.SUSPENDED)
        # 1-3: disarm, disengage, unrequested mode change
        if self.state in active and not obs.armed:
            self._go(t, S.RELEASED, "disarmed", trans)
        elif self.state in active and disengage:
            self._go(t, S.RELEASED, f"disengage requested ({disengage[0].value})", trans)
        elif self.state in active and changed:
            self._mode_changed(t, obs, trans)
        # 4: bounded waits
        wanted = obs.hold_mode or d.companion_mode
        if self.state == S.ENGAGED:
            if m.mode == wanted:
                m.pending_since = None
            elif m.pending_since is None:
                m.pending_since = t
            elif t - m.pending_since > c.engage_timeout_s + _EPS:
                self._go(t, S.RELEASED, f"autopilot did not enter {wanted} within {c.engage_timeout_s:g} s", trans)
        if self.state == S.SUSPENDED and t - m.suspended_since > c.max_suspended_s + _EPS:
            self._go(t, S.RELEASED, f"{d.companion_mode} not retaken within {c.max_suspended_s:g} s", trans)
        # 5: engage
        if start in (S.STANDBY, S.RELEASED) and self.state == start and engage:
            why = self.engage_refusal(obs)
            if why is not None:
                r = Refusal(t, engage[0], f"engage refused: {why}")
                refs.append(r)
                self.refused.append(r)
            else:
                self._go(t, S.ENGAGED, f"engage requested ({engage[0].value})", trans)
                m.pending_since = None if m.mode == wanted else t
                m.loss_t = -math.inf
                m.last_request_t = -math.inf
        return self._output(t, obs, wanted, trans, refs)

    def _mode_changed(self, t: float, obs: AuthorityObservation, trans: list[Transition]) -> None:
        c, d, m, S = self.config, self.dialect, self._m, AuthorityState
        mode = obs.mode
        if mode == d.companion_mode:
            if self.state == S.SUSPENDED:
                self._go(t, S.ENGAGED, f"retaken: autopilot back in {mode}", trans)
            return
        if mode in m.own:
            return                                  # the companion asked for it (hold mode)
        timeout = obs.fallback_reported or t - m.loss_t <= c.fallback_grace_s + _EPS
        if d.is_fallback(mode) and timeout:
            what = f"autopilot fell back to {mode} on its setpoint timeout after a link loss"
            if self.state == S.SUSPENDED:
                return                              # still the same fallback episode
            if not c.retake_after_timeout:
                self._go(t, S.RELEASED, f"{what}; retake_after_timeout is off", trans)
            elif self._retakes_in_window(t) >= c.max_retakes:
                self._go(t, S.RELEASED, f"{what}; retake limit reached ({c.max_retakes} in "
                                        f"{c.retake_window_s:g} s)", trans)
            else:
                m.retakes.append(t)
                self._go(t, S.SUSPENDED, f"{what}; retaking", trans)
            return
        self._go(t, S.RELEASED, f"mode changed to {mode}, not requested by the companion", trans)

    def _output(self, t: float, obs: AuthorityObservation, wanted: str, trans: list[Transition],
                refs: list[Refusal]) -> AuthorityOutput:
        c, d, m, S = self.config, self.dialect, self._m, AuthorityState
        may, pre, req = False, False, None
        if self.state == S.SUSPENDED:
            wanted = d.companion_mode
        if self.state in (S.ENGAGED, S.SUSPENDED):
            in_mode = m.mode == d.companion_mode
            may = self.state == S.ENGAGED and in_mode and obs.armed and obs.hold_mode is None
            if m.mode != wanted:
                ready = True
                if wanted == d.companion_mode and d.prestream_required:
                    pre = True
                    if m.prestream_since is None:
                        m.prestream_since = t
                    ready = t - m.prestream_since >= d.prestream_min_s - _EPS
                else:
                    m.prestream_since = None
                if (ready and obs.armed and not obs.link_lost
                        and t - m.last_request_t >= c.mode_request_interval_s - _EPS):
                    req = wanted
                    m.last_request_t = t
                    m.own[wanted] = t
            else:
                m.prestream_since = None
        return AuthorityOutput(self.state, may, pre, req, tuple(trans), tuple(refs))
