"""DM-RS radar echo synthesis: the channel matrix of eq. (26)/(31). Stands in for the radio.

After the receiver divides the received DM-RS symbols by the transmitted ones
(eq. 26), each UAV holds the ``[M_J, N_J]`` channel matrix (rows: DM-RS OFDM
symbols at their true, non-uniform indices ``w``; columns: DM-RS subcarriers
``q``)::

    z[m, n] = b exp(-j (alpha_n r + s beta_m r_dot)) + noise,  noise ~ CN(0, sigma^2)

with ``alpha_n = 4 pi df q_n / c``, ``beta_m = 4 pi fc Ts w_m / c`` and the
Doppler sign ``s`` of :func:`companion.isac.dmrs.doppler_sign` (``+1``
"physical": a receding target has a negative Doppler shift; ``-1`` "paper":
eq. 26 as printed). The per-resource-element SNR is ``|b|^2 / sigma^2`` (eq. 31,
``|A_mn| = 1`` for the QPSK DM-RS). Like the paper, the model has a single
point target, no range migration within the 1.25 ms frame, and no
inter-symbol interference beyond the cyclic prefix.

Everything is vectorised over a leading batch (UAVs, Monte Carlo trials) and all
randomness comes from the caller's ``numpy.random.Generator``.

Scene model (:func:`synthesize_scene`, label-free sensing, issue 14): one channel per
UAV per sensing period, the sum of every reflector in view (obstacles, the other
formation UAVs, optional ground clutter), targets beyond the unambiguous region
folded by the grid itself, with optional cyclic-prefix overrun and range
migration (:class:`EchoOptions`; :meth:`EchoOptions.paper` reproduces eq. 26).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.constants import AIRFRAME_RCS_M2, SPEED_OF_LIGHT_MPS
from companion.isac.dmrs import DmrsConfig, check_in_region, doppler_sign
from companion.isac.snr import SNR_DB_LIMITS, SnrModel, check_snr_db


def channel_mean(range_m, range_rate_mps, gain, config: DmrsConfig | None = None,
                 convention: str = "physical") -> np.ndarray:
    """Noise-free channel matrix ``g_mn`` of eq. (33), ``[..., M_J, N_J] complex128``.

    ``range_m`` (m), ``range_rate_mps`` (m/s, d(range)/dt) and the complex gain
    ``gain`` (``b = xi A``) broadcast to a batch shape ``[...]``. No region check:
    this is the model function the FIM is built from (use :func:`synthesize_channel`
    for echoes).
    """
    config = DmrsConfig.paper_table1() if config is None else config
    s = doppler_sign(convention)
    r, v, g = np.broadcast_arrays(np.asarray(range_m, dtype=np.float64),
                                  np.asarray(range_rate_mps, dtype=np.float64),
                                  np.asarray(gain, dtype=np.complex128))
    ph_n = np.exp(-1j * r[..., None] * config.range_phase_rad_per_m)              # [..., N_J]
    ph_m = np.exp(-1j * s * v[..., None] * config.range_rate_phase_rad_per_mps)   # [..., M_J]
    return (g[..., None, None] * ph_m[..., :, None]) * ph_n[..., None, :]


def synthesize_channel(range_m, range_rate_mps, config: DmrsConfig | None = None,
                       snr_db: float | np.ndarray | SnrModel = 20.0,
                       rng: np.random.Generator | None = None, *, gain=None,
                       convention: str = "physical") -> np.ndarray:
    """Noisy DM-RS channel matrices of eq. (26)/(31), ``[..., M_J, N_J] complex128``.

    Parameters
    ----------
    range_m, range_rate_mps:
        true range (m) and range rate (m/s, positive receding), any broadcastable
        shape ``[...]`` (e.g. ``[P]`` UAVs); must lie in the unambiguous region of
        ``config`` (``ValueError`` otherwise, never a wrap).
    config:
        :class:`DmrsConfig` (default: the paper's Table 1).
    snr_db:
        per-resource-element SNR in dB (scalar or ``[...]``), or an SNR model with
        ``snr_db(range_m)`` such as :class:`companion.isac.snr.RadarEquationSnr`.
    rng:
        the run's ``numpy.random.Generator`` (required: the only randomness source).
    gain:
        complex gain ``b`` (``[...]``). Default: ``|b| = sqrt(SNR)`` with unit noise
        variance and a uniform random phase from ``rng``. If given, the noise
        variance is ``|b|^2 / SNR``.
    convention:
        Doppler sign convention, "physical" (default) or "paper".
    """
    config = DmrsConfig.paper_table1() if config is None else config
    if not isinstance(config, DmrsConfig):
        raise ValueError(f"config must be a DmrsConfig, got {type(config).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator (the run's seeded source)")
    doppler_sign(convention)
    r, v = check_in_region(range_m, range_rate_mps, config)
    if isinstance(snr_db, SnrModel):
        snr = check_snr_db(snr_db.snr_db(r))
    else:
        snr = check_snr_db(snr_db)
    shape = np.broadcast_shapes(r.shape, v.shape, snr.shape,
                                () if gain is None else np.shape(gain))
    r, v, snr = (np.broadcast_to(x, shape) for x in (r, v, snr))
    snr_lin = 10.0 ** (snr / 10.0)
    if gain is None:
        phase = rng.uniform(0.0, 2.0 * np.pi, size=shape)
        b = np.sqrt(snr_lin) * np.exp(1j * phase)
        noise_var = np.ones(shape)
    else:
        b = np.broadcast_to(np.asarray(gain, dtype=np.complex128), shape)
        if not np.all(np.isfinite(b)):
            raise ValueError("gain must be finite")
        if np.any(np.abs(b) == 0.0):
            raise ValueError("gain must be non-zero")
        noise_var = np.abs(b) ** 2 / snr_lin
    z = channel_mean(r, v, b, config, convention)
    std = np.sqrt(noise_var / 2.0)[..., None, None]
    noise = rng.standard_normal(z.shape + (2,))
    z += std * (noise[..., 0] + 1j * noise[..., 1])
    return z


# =========================================================================== scene model
#: Echo models: "paper" = eq. (26), one clean echo per obstacle (:func:`synthesize_channel`,
#: labelled by the world); "scene" = one channel per UAV, the sum of every reflector
#: in view (:func:`synthesize_scene`).
ECHO_MODELS: tuple[str, ...] = ("paper", "scene")

#: Cyclic-prefix overrun models (:class:`EchoOptions`); "none" is the paper's.
CP_OVERRUN_MODELS: tuple[str, ...] = ("none", "linear")

#: Reflector kinds in :class:`SceneEcho` (truth for the referee and benches only).
KIND_OBSTACLE, KIND_FRIEND, KIND_CLUTTER = 0, 1, 2


@dataclass(frozen=True)
class EchoOptions:
    """Physics options of the scene echo; :meth:`paper` gives the paper's settings.

    - ``model``: "paper" or "scene" (:data:`ECHO_MODELS`; the world dispatches on it).
    - ``include_friends`` / ``airframe_rcs_m2``: every other formation UAV is a
      reflector with this RCS (default :data:`~companion.constants.AIRFRAME_RCS_M2`,
      0.5 m^2; paper: no friends).
    - ``clutter_cnr_db``: ground clutter, total clutter-to-noise ratio per RE in dB, or
      ``None`` (paper: none). The ground return is ``clutter_patches`` point patches on
      the ground plane under the UAV, off-nadir angles uniform in
      ``[0, clutter_max_off_nadir_deg]`` and azimuths uniform (so slant ranges from the
      height above ground to ``h / cos(max)``), Rayleigh amplitudes sharing the CNR
      equally, each with the Doppler of the static ground seen from the moving UAV.
    - ``cp_overrun``: "none" (paper: eq. 26 holds at every range) or "linear": beyond
      the cyclic-prefix range a fraction ``dtau / T_u`` of the FFT window misses the
      echo (``dtau = 2r/c - T_cp``, ``T_u = 1/df``): amplitude ``1 - dtau/T_u``
      (0 beyond ``T_cp + T_u``), the lost power ``|b|^2 (1 - a^2)`` added as white
      interference (ISI + ICI approximated as white noise, a stated approximation).
    - ``range_migration``: False (paper: the range is frozen over the 1.25 ms frame) or
      True: the range moves by ``r_dot t_m`` during the frame, adding the
      range-Doppler coupling phase ``-s alpha_n r_dot t_m`` (``t_m = w_m Ts``), i.e. the
      exact two-way phase ``-4 pi (fc + q_n df)(r + r_dot t_m) / c``.
    - ``max_visible_range_m``: reflectors farther than this are not in view (m).
    """

    model: str = "scene"
    include_friends: bool = True
    airframe_rcs_m2: float = AIRFRAME_RCS_M2
    clutter_cnr_db: float | None = None
    clutter_patches: int = 16
    clutter_max_off_nadir_deg: float = 60.0
    cp_overrun: str = "none"
    range_migration: bool = False
    max_visible_range_m: float = 5000.0

    def __post_init__(self) -> None:
        if self.model not in ECHO_MODELS:
            raise ValueError(f"model must be one of {ECHO_MODELS}, got {self.model!r}")
        if self.cp_overrun not in CP_OVERRUN_MODELS:
            raise ValueError(f"cp_overrun must be one of {CP_OVERRUN_MODELS}, got {self.cp_overrun!r}")
        for name in ("include_friends", "range_migration"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be a bool, got {getattr(self, name)!r}")
        for name in ("airframe_rcs_m2", "max_visible_range_m"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v!r}")
        if self.clutter_cnr_db is not None:
            check_snr_db(self.clutter_cnr_db, "clutter_cnr_db")
        if isinstance(self.clutter_patches, bool) or not isinstance(self.clutter_patches, int) \
                or not 1 <= self.clutter_patches <= 4096:
            raise ValueError(f"clutter_patches must be an integer in [1, 4096], got {self.clutter_patches!r}")
        if not 0.0 <= float(self.clutter_max_off_nadir_deg) < 89.0:
            raise ValueError(f"clutter_max_off_nadir_deg must be in [0, 89), got {self.clutter_max_off_nadir_deg!r}")

    @classmethod
    def paper(cls) -> "EchoOptions":
        """The paper's settings: eq. (26) echoes, no friends, no clutter, no CP overrun, no migration."""
        return cls(model="paper", include_friends=False, clutter_cnr_db=None,
                   cp_overrun="none", range_migration=False)


@dataclass(frozen=True)
class SceneEcho:
    """One sensing period of the scene model. ``channels`` is what the radio hands over;
    everything else is truth (world, referee, benches only; never estimation).

    ``channels`` ``[P, M_J, N_J] complex128``; per (sensor ``p``, reflector slot ``k``)
    ``[P, K]`` arrays: true (unfolded) ``range_m``, ``range_rate_mps``, per-RE
    ``snr_db`` after CP attenuation against the total noise ``noise_var`` (``-inf``
    where absent), ``present`` (in view, not
    the sensor itself); ``kind`` ``[P, K] int`` (:data:`KIND_OBSTACLE` ...),
    ``source_index`` ``[P, K] int`` (obstacle index, UAV index, or patch index);
    ``noise_var`` ``[P]`` (1 + CP interference).
    """

    channels: np.ndarray
    range_m: np.ndarray
    range_rate_mps: np.ndarray
    snr_db: np.ndarray
    present: np.ndarray
    kind: np.ndarray
    source_index: np.ndarray
    noise_var: np.ndarray


def folded_range_m(range_m, config: DmrsConfig | None = None) -> np.ndarray:
    """Range at which the grid shows a target: ``range mod c/(4 df)`` (m, same shape)."""
    config = DmrsConfig.paper_table1() if config is None else config
    return np.mod(np.asarray(range_m, dtype=np.float64), config.max_range_m)


def pair_ranges_and_rates(sensor_pos, sensor_vel, reflector_pos, reflector_vel):
    """Range ``|x_k - u_p|`` (m) and range rate ``(x_k - u_p).(v_k - v_p) / r`` (m/s).

    ``sensor_*`` ``[P, 3]``, ``reflector_*`` ``[P, K, 3]`` or ``[K, 3]`` (ENU, m and m/s).
    Returns ``[P, K]`` each; a zero range gives rate 0.
    """
    d = np.asarray(reflector_pos) - np.asarray(sensor_pos)[:, None, :]
    w = np.asarray(reflector_vel) - np.asarray(sensor_vel)[:, None, :]
    r = np.sqrt(np.einsum("pkc,pkc->pk", d, d))
    rd = np.einsum("pkc,pkc->pk", d, w) / np.where(r > 0.0, r, 1.0)
    return r, rd


def cp_overrun_amplitude(range_m, config: DmrsConfig, model: str = "none") -> np.ndarray:
    """Echo amplitude factor for a delay beyond the cyclic prefix (:class:`EchoOptions`)."""
    r = np.asarray(range_m, dtype=np.float64)
    if model == "none":
        return np.ones_like(r)
    if model != "linear":
        raise ValueError(f"cp_overrun must be one of {CP_OVERRUN_MODELS}, got {model!r}")
    t_u = 1.0 / config.subcarrier_spacing_hz
    over = np.maximum(0.0, 2.0 * r / SPEED_OF_LIGHT_MPS - config.cyclic_prefix_s)
    return np.clip(1.0 - over / t_u, 0.0, 1.0)


def _clutter_geometry(sensor_pos, sensor_vel, ground_alt_m, options: EchoOptions, rng):
    """Ground patches ``[P, C, 3]`` (static) and their power shares ``[P, C]`` (sum 1)."""
    p, c = sensor_pos.shape[0], options.clutter_patches
    h = sensor_pos[:, 2] - ground_alt_m
    theta = np.deg2rad(options.clutter_max_off_nadir_deg) * rng.uniform(size=(p, c))
    az = rng.uniform(0.0, 2.0 * np.pi, size=(p, c))
    share = rng.exponential(size=(p, c)) / c                         # Rayleigh amplitudes
    horiz = np.maximum(h, 0.0)[:, None] * np.tan(theta)
    pos = np.empty((p, c, 3))
    pos[..., 0] = sensor_pos[:, None, 0] + horiz * np.cos(az)
    pos[..., 1] = sensor_pos[:, None, 1] + horiz * np.sin(az)
    pos[..., 2] = ground_alt_m
    return pos, share, h > 0.5


def _reflector_snr_db(r, rcs, snr) -> np.ndarray:
    """Per-RE SNR (dB) of reflectors at ranges ``r`` with RCS ``rcs`` (``[P, K]``)."""
    if isinstance(snr, SnrModel):
        floor = getattr(snr, "min_range_m", 0.0)
        out = np.asarray(snr.snr_db(np.maximum(r, floor)), dtype=np.float64)
        ref = getattr(snr, "rcs_m2", None)
        if ref is not None:                # radar equation: scale by the reflector's RCS
            out = out + 10.0 * np.log10(rcs / ref)
        return out
    return np.broadcast_to(check_snr_db(snr), r.shape).astype(np.float64)


def synthesize_scene(sensor_pos_enu_m, sensor_vel_enu_mps, obstacle_pos_enu_m,
                     obstacle_vel_enu_mps, rng: np.random.Generator, *,
                     obstacle_rcs_m2=1.0, snr_db: float | SnrModel = 20.0,
                     config: DmrsConfig | None = None, options: EchoOptions | None = None,
                     ground_alt_m: float = 0.0, convention: str = "physical") -> SceneEcho:
    """Scene echo: one DM-RS channel per UAV, the sum of every reflector in view (eq. 26 summed).

    ``z_p[m, n] = sum_k b_pk exp(-j(alpha_n r_pk + s beta_m rdot_pk)) [x migration] + noise``,
    noise ``CN(0, noise_var_p)``, ``noise_var_p = 1 + CP interference``.

    Parameters
    ----------
    sensor_pos_enu_m, sensor_vel_enu_mps: ``[P, 3]`` the formation (m, m/s, ENU).
    obstacle_pos_enu_m, obstacle_vel_enu_mps: ``[R, 3]`` obstacles (``R`` may be 0).
    rng: the run's Generator (draw order: clutter geometry if enabled, gain phases
        ``[P, K]``, noise ``[P, M_J, N_J, 2]``; with one obstacle, the paper options and
        a fixed SNR this is exactly :func:`synthesize_channel`'s draw order).
    obstacle_rcs_m2: scalar or ``[R]`` m^2 (used by a radar-equation SNR model only).
    snr_db: per-RE SNR in dB for every obstacle and friend (paper: 20 dB), or an
        :class:`SnrModel`; a model with an ``rcs_m2`` field (``RadarEquationSnr``) is
        scaled by each reflector's RCS: ``snr(r) + 10 log10(rcs / model.rcs_m2)``.
    options: :class:`EchoOptions` (default: scene, friends at 0.5 m^2, no clutter,
        no CP overrun, no migration).

    Targets beyond ``max_range_m`` are not dropped: the physical delay and Doppler are
    synthesised on the true grid, which folds range modulo ``c/(4 df)`` and aliases
    the range rate through the non-uniform DM-RS symbol pattern. Reflectors whose
    SNR falls below the accepted floor (-60 dB) or beyond ``max_visible_range_m`` are
    absent; SNR above the ceiling is clipped.
    """
    config = DmrsConfig.paper_table1() if config is None else config
    options = EchoOptions() if options is None else options
    if not isinstance(config, DmrsConfig):
        raise ValueError(f"config must be a DmrsConfig, got {type(config).__name__}")
    if not isinstance(options, EchoOptions):
        raise ValueError(f"options must be EchoOptions, got {type(options).__name__}")
    if not isinstance(rng, np.random.Generator):
        raise ValueError("rng must be a numpy.random.Generator (the run's seeded source)")
    s = doppler_sign(convention)
    up, uv = _check_xyz("sensor_pos_enu_m", sensor_pos_enu_m), _check_xyz("sensor_vel_enu_mps", sensor_vel_enu_mps)
    op, ov = _check_xyz("obstacle_pos_enu_m", obstacle_pos_enu_m), _check_xyz("obstacle_vel_enu_mps", obstacle_vel_enu_mps)
    if up.shape != uv.shape or up.shape[0] < 1:
        raise ValueError(f"sensor_pos/vel must both be [P, 3] with P >= 1, got {up.shape}, {uv.shape}")
    if op.shape != ov.shape:
        raise ValueError(f"obstacle_pos/vel must both be [R, 3], got {op.shape}, {ov.shape}")
    p, n_obs = up.shape[0], op.shape[0]
    rcs_obs = np.broadcast_to(np.asarray(obstacle_rcs_m2, dtype=np.float64), (n_obs,))
    if not np.all(np.isfinite(rcs_obs)) or np.any(rcs_obs <= 0.0):
        raise ValueError("obstacle_rcs_m2 must be finite and > 0")
    if not math.isfinite(ground_alt_m):
        raise ValueError("ground_alt_m must be finite")

    # reflector slots: obstacles, then every UAV (self masked), then clutter patches
    pos = [np.broadcast_to(op, (p, n_obs, 3))]
    vel = [np.broadcast_to(ov, (p, n_obs, 3))]
    rcs = [np.broadcast_to(rcs_obs, (p, n_obs))]
    kind = [np.full((p, n_obs), KIND_OBSTACLE)]
    src = [np.broadcast_to(np.arange(n_obs), (p, n_obs))]
    present = [np.ones((p, n_obs), dtype=bool)]
    if options.include_friends and p > 1:
        pos.append(np.broadcast_to(up, (p, p, 3)))
        vel.append(np.broadcast_to(uv, (p, p, 3)))
        rcs.append(np.full((p, p), options.airframe_rcs_m2))
        kind.append(np.full((p, p), KIND_FRIEND))
        src.append(np.broadcast_to(np.arange(p), (p, p)))
        present.append(~np.eye(p, dtype=bool))
    clutter_share = None
    if options.clutter_cnr_db is not None:
        cpos, clutter_share, above = _clutter_geometry(up, uv, ground_alt_m, options, rng)
        c = cpos.shape[1]
        pos.append(cpos)
        vel.append(np.zeros((p, c, 3)))
        rcs.append(np.ones((p, c)))
        kind.append(np.full((p, c), KIND_CLUTTER))
        src.append(np.broadcast_to(np.arange(c), (p, c)))
        present.append(np.broadcast_to(above[:, None], (p, c)))
    pos, vel = np.concatenate(pos, axis=1), np.concatenate(vel, axis=1)
    rcs, kind = np.concatenate(rcs, axis=1), np.concatenate(kind, axis=1)
    src, present = np.concatenate(src, axis=1), np.concatenate(present, axis=1)

    r, rd = pair_ranges_and_rates(up, uv, pos, vel)
    present = present & (r > 1e-6) & (r <= options.max_visible_range_m)
    snr = _reflector_snr_db(r, rcs, snr_db)
    if clutter_share is not None:
        is_c = kind == KIND_CLUTTER
        snr = np.where(is_c, 0.0, snr)
        snr[is_c] = options.clutter_cnr_db + 10.0 * np.log10(clutter_share.ravel())
    lo, hi = SNR_DB_LIMITS
    present &= snr >= lo
    amp = np.sqrt(10.0 ** (np.minimum(snr, hi) / 10.0))
    amp = np.where(present, amp, 0.0)
    a_cp = cp_overrun_amplitude(r, config, options.cp_overrun)
    noise_var = 1.0 + np.sum(amp**2 * (1.0 - a_cp**2), axis=1)                   # [P]
    amp = amp * a_cp
    phase = rng.uniform(0.0, 2.0 * np.pi, size=r.shape)
    b = amp * np.exp(1j * phase)                                                   # [P, K]
    ph_n = np.exp(-1j * r[..., None] * config.range_phase_rad_per_m)               # [P, K, N]
    ph_m = b[..., None] * np.exp(-1j * s * rd[..., None] * config.range_rate_phase_rad_per_mps)
    if options.range_migration:
        t_m = config.dmrs_symbol_indices * config.symbol_duration_s                # [M] s
        mig = np.exp(-1j * s * (rd[..., None, None] * t_m[:, None])
                     * config.range_phase_rad_per_m)                               # [P, K, M, N]
        z = np.einsum("pkm,pkn,pkmn->pmn", ph_m, ph_n, mig)
    else:
        z = np.swapaxes(ph_m, -1, -2) @ ph_n                                       # [P, M, N]
    std = np.sqrt(noise_var / 2.0)[:, None, None]
    noise = rng.standard_normal(z.shape + (2,))
    z = z + std * (noise[..., 0] + 1j * noise[..., 1])
    snr_out = np.where(present, 20.0 * np.log10(np.maximum(amp, 1e-300)) - 10.0 * np.log10(noise_var)[:, None], -np.inf)
    return SceneEcho(z, r, rd, snr_out, present, kind, np.ascontiguousarray(src), noise_var)


def _check_xyz(name: str, x) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 1 and a.size == 0:
        a = a.reshape(0, 3)
    if a.ndim != 2 or a.shape[1] != 3:
        raise ValueError(f"{name} must have shape [n, 3], got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite (found NaN or inf)")
    return a
