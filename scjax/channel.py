"""V2V channel: 3GPP TR 37.885 highway path loss, blockage, shadowing, fading, capacity.

The capacity of a link over a bandwidth share ``b`` is ``b log2(1 + s / b)`` with the
*spectral SNR* ``s = H P_T / rho_n`` (Hz). Eq. 1 of the paper is the special case
``b = W / N``. The random terms (NLOSv blockage loss, shadowing, fast fading) are separate
functions so a caller can switch each off; :func:`link_gain_linear` composes them for a
batch of geometries.

Conventions, as 3GPP TR 37.885 V15.3.0 Sec. 6.2 (highway) specifies them and ns-3 applies
them (``src/propagation/model/three-gpp-v2v-propagation-loss-model.cc``,
``src/buildings/model/three-gpp-v2v-channel-condition-model.cc``,
``src/spectrum/model/three-gpp-channel-model.cc``):

- the NLOSv case follows the antenna and blocker heights (:func:`nlosv_case`): scjax's
  1.5 m antennas under the scene's 1.6 m vehicles give 9 dB, sigma 4.5 dB;
- the blockage loss is log-normal with the standard's mean and sigma in dB (never <= 0);
- P_LOS keeps falling beyond 475 m, ``max(0, 0.54 - 0.001 (d - 475))``;
- the Rician K-factor of LOS links is drawn per link, normal in dB, mean 9 dB, sigma 3.5 dB.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from scjax import _random, units
from scjax import _validate as v
from scjax._jit import cached_jit
from scjax.errors import InputError

__all__ = [
    "BLOCKAGES",
    "FADINGS",
    "Blockage",
    "Fading",
    "BlockageKind",
    "ChannelConfig",
    "FadingKind",
    "NlosvCase",
    "capacity_bps",
    "fading_power",
    "line_of_sight_blocked",
    "link_gain_from_distance",
    "link_gain_linear",
    "los_probability",
    "nlosv_case",
    "nlosv_loss_db",
    "nlosv_loss_mean_db",
    "nlosv_loss_sigma_db",
    "path_loss_db",
    "rician_k_factor_db",
    "segment_hits_box",
    "shadowing_db",
    "spectral_snr_hz",
    "subchannel_capacity_bps",
    "to_box_frame",
]

FadingKind = Literal["auto", "rayleigh", "rician", "none"]
BlockageKind = Literal["geometric", "probabilistic", "los"]
NlosvCase = Literal["above", "below", "otherwise"]
#: Antenna heights: one height for both antennas, or ``(tx_m, rx_m)``.
Heights = float | tuple[float, float]


@dataclasses.dataclass(frozen=True)
class ChannelConfig:
    """Channel model settings (hashable: pass as a static argument).

    Attributes:
        fc_ghz: carrier frequency, GHz (5.9, ITS band).
        shadowing_sigma_db: log-normal shadowing std, dB (3 dB for highway LOS and NLOSv).
        fading: ``"auto"`` (Rician K for LOS links, Rayleigh for NLOSv), ``"rayleigh"``,
            ``"rician"`` or ``"none"``.
        rician_k_db: mean Rician K-factor, dB (9 dB, TR 37.885 highway LOS).
        k_factor_sigma_db: standard deviation of K around ``rician_k_db``, dB (3.5 dB, TR
            37.885 highway LOS; ns-3 "V2V-Highway" ``m_sigK``): K is drawn once per link,
            normal in dB, like the fading it shapes; 0 fixes K.
        antenna_gain_dbi: gain of each of the two antennas, dBi (3 dBi in TR 37.885's
            evaluation assumptions; 0 reproduces a gain-free link budget).
        blockage: ``"geometric"`` (NLOSv when another vehicle's box cuts the line of sight),
            ``"probabilistic"`` (NLOSv with probability 1 - P_LOS(d)) or ``"los"`` (never).
        antenna_height_m: height of the antennas above the road, m, both (a float) or
            ``(tx, rx)`` (1.5 m, TR 37.885 passenger cars).
        vehicle_height_m: height of the blockers, the scene's vehicles, m (1.6 m, TR 37.885
            vehicle types 1 and 2). With the antennas it picks the NLOSv case
            (:func:`nlosv_case`); the defaults give "below": 9 dB, sigma 4.5 dB.
    """

    fc_ghz: float = units.CARRIER_GHZ
    shadowing_sigma_db: float = units.SHADOWING_SIGMA_DB
    fading: FadingKind = "auto"
    rician_k_db: float = units.RICIAN_K_DB
    k_factor_sigma_db: float = units.RICIAN_K_SIGMA_DB
    antenna_gain_dbi: float = units.ANTENNA_GAIN_DBI
    blockage: BlockageKind = "geometric"
    antenna_height_m: Heights = units.ANTENNA_HEIGHT_M
    vehicle_height_m: float = units.VEHICLE_HEIGHT_M

    def __post_init__(self):
        v.check_positive("fc_ghz", self.fc_ghz)
        v.check_nonnegative("shadowing_sigma_db", self.shadowing_sigma_db)
        v.check_finite("rician_k_db", self.rician_k_db)
        v.check_nonnegative("k_factor_sigma_db", self.k_factor_sigma_db)
        v.check_finite("antenna_gain_dbi", self.antenna_gain_dbi)
        _check_heights(self.antenna_height_m, self.vehicle_height_m)
        if self.fading not in FADINGS:
            raise InputError(f"fading must be {'/'.join(FADINGS)}, got {self.fading!r}")
        if self.blockage not in BLOCKAGES:
            raise InputError(f"blockage must be {'/'.join(BLOCKAGES)}, got {self.blockage!r}")

    @property
    def nlosv_case(self) -> NlosvCase:
        """The NLOSv case of TR 37.885 Table 6.2.1-1 these heights select."""
        return nlosv_case(antenna_height_m=self.antenna_height_m,
                          vehicle_height_m=self.vehicle_height_m)


def _check_heights(antenna_height_m, vehicle_height_m):
    pair = antenna_height_m if isinstance(antenna_height_m, tuple) else (antenna_height_m,)
    if len(pair) not in (1, 2):
        raise InputError(f"antenna_height_m must be a height or (tx, rx), got {antenna_height_m!r}")
    for h in pair:
        v.check_finite("antenna_height_m", h)
        v.check_positive("antenna_height_m", h)
    v.check_finite("vehicle_height_m", vehicle_height_m)
    v.check_positive("vehicle_height_m", vehicle_height_m)


# --- Deterministic terms ----------------------------------------------------------------


def path_loss_db(distance_m, *, fc_ghz: float = units.CARRIER_GHZ):
    """Mean highway LOS path loss, dB: ``32.4 + 20 log10(d) + 20 log10(fc)``.

    TR 37.885 Table 6.2.1-1 (highway LOS); no random terms. ``distance_m`` any shape,
    metres (> 0; the 3GPP model is specified from a few metres up).
    """
    v.check_positive("distance_m", distance_m)
    v.check_positive("fc_ghz", fc_ghz)
    if units._is_host(distance_m):
        dtype = units._host_float(distance_m)
        log10 = functools.partial(units._host_exact, np.log10, dtype=dtype)
        return _path_loss_db(np.asarray(distance_m, dtype), dtype.type(fc_ghz), log10=log10)
    return _path_loss_db(jnp.asarray(distance_m), fc_ghz)


def _path_loss_db(distance_m, fc_ghz, *, log10=jnp.log10):
    return 32.4 + 20.0 * log10(distance_m) + 20.0 * log10(fc_ghz)


def los_probability(distance_m):
    """Highway LOS probability, TR 37.885 Table 6.2-1 (as ns-3's
    ``ThreeGppV2vHighwayChannelConditionModel::ComputePlos``).

    ``min(1, 2.1013e-6 d^2 - 0.002 d + 1.0193)`` for d <= 475 m and
    ``max(0, 0.54 - 0.001 (d - 475))`` beyond (0 from 1015 m on). ``distance_m`` any shape,
    metres (the 2D distance).
    """
    v.check_nonnegative("distance_m", distance_m)
    if units._is_host(distance_m):
        return _los_probability(np.asarray(distance_m, units._host_float(distance_m)), xp=np)
    return _los_probability(jnp.asarray(distance_m))


def _los_probability(distance_m, *, xp=jnp):
    d = distance_m
    near = xp.minimum(1.0, 2.1013e-6 * d**2 - 0.002 * d + 1.0193)
    far = xp.maximum(0.0, 0.54 - 0.001 * (d - 475.0))
    return xp.clip(xp.where(d <= 475.0, near, far), 0.0, 1.0)


def nlosv_case(
    *, antenna_height_m: Heights = units.ANTENNA_HEIGHT_M,
    vehicle_height_m: float = units.VEHICLE_HEIGHT_M,
) -> NlosvCase:
    """Which NLOSv blockage case of TR 37.885 Table 6.2.1-1 applies.

    ``"above"``: the lower antenna is above the blocker (``min(h_tx, h_rx) > h_blocker``,
    no extra loss); ``"below"``: the higher antenna is below it (``max(...) < h_blocker``,
    9 dB, sigma 4.5 dB); ``"otherwise"`` (5 dB, sigma 4 dB), which includes exactly one
    antenna above the blocker and antennas level with it (strict inequalities, as in the
    standard and ns-3's ``GetAdditionalNlosvLoss``). ``antenna_height_m``: both antennas'
    height or ``(tx, rx)``, m; ``vehicle_height_m``: the blocker's height, m.
    """
    _check_heights(antenna_height_m, vehicle_height_m)
    pair = antenna_height_m if isinstance(antenna_height_m, tuple) else (antenna_height_m,) * 2
    if min(pair) > vehicle_height_m:
        return "above"
    if max(pair) < vehicle_height_m:
        return "below"
    return "otherwise"


# TR 37.885 Table 6.2.1-1, NLOSv additional loss: (base mean, sigma) in dB per case.
_NLOSV_TABLE = {"above": (0.0, 0.0), "below": (9.0, 4.5), "otherwise": (5.0, 4.0)}


def nlosv_loss_mean_db(
    distance_m, *, antenna_height_m: Heights = units.ANTENNA_HEIGHT_M,
    vehicle_height_m: float = units.VEHICLE_HEIGHT_M,
):
    """Mean of the NLOSv additional blockage loss A, dB (TR 37.885 Table 6.2.1-1).

    ``base + max(0, 15 log10 d - 41)`` with base 9 dB ("below") or 5 dB ("otherwise");
    0 when both antennas are above the blocker (:func:`nlosv_case`). ``distance_m`` any
    shape, metres.
    """
    case = nlosv_case(antenna_height_m=antenna_height_m, vehicle_height_m=vehicle_height_m)
    base = _NLOSV_TABLE[case][0]
    if units._is_host(distance_m):
        dtype = units._host_float(distance_m)
        log_d = units._host_exact(np.log10, np.asarray(distance_m, dtype), dtype)
        mean = base + np.maximum(0.0, 15.0 * log_d - 41.0)
        return mean if case != "above" else np.zeros_like(mean)
    mean = base + jnp.maximum(0.0, 15.0 * jnp.log10(jnp.asarray(distance_m)) - 41.0)
    return mean if case != "above" else jnp.zeros_like(mean)


def nlosv_loss_sigma_db(
    *, antenna_height_m: Heights = units.ANTENNA_HEIGHT_M,
    vehicle_height_m: float = units.VEHICLE_HEIGHT_M,
) -> float:
    """Standard deviation of the NLOSv additional blockage loss A, dB (TR 37.885 Table
    6.2.1-1): 4.5 dB ("below"), 4 dB ("otherwise"), 0 ("above")."""
    case = nlosv_case(antenna_height_m=antenna_height_m, vehicle_height_m=vehicle_height_m)
    return _NLOSV_TABLE[case][1]


# --- Random terms -----------------------------------------------------------------------


def nlosv_loss_db(
    key, distance_m, *, antenna_height_m: Heights = units.ANTENNA_HEIGHT_M,
    vehicle_height_m: float = units.VEHICLE_HEIGHT_M,
):
    """One draw of the NLOSv blockage loss A, dB, same shape as ``distance_m``.

    A is log-normal with the standard's mean ``mu`` and standard deviation ``sigma`` in dB
    (:func:`nlosv_loss_mean_db`, :func:`nlosv_loss_sigma_db`), as ns-3's
    ``ThreeGppV2vUrbanPropagationLossModel::GetAdditionalNlosvLoss`` draws it:
    ``A = exp(m + s Z)``, ``Z ~ N(0, 1)``, ``m = ln(mu^2 / sqrt(sigma^2 + mu^2))``,
    ``s = sqrt(ln(1 + sigma^2 / mu^2))``, so ``E[A] = mu``, ``sd[A] = sigma`` and A > 0.
    Exactly 0 when both antennas are above the blocker.
    """
    d = jnp.asarray(distance_m)
    kw = dict(antenna_height_m=antenna_height_m, vehicle_height_m=vehicle_height_m)
    mean_db, sigma_db = nlosv_loss_mean_db(d, **kw), nlosv_loss_sigma_db(**kw)
    if sigma_db == 0.0:  # no draw to make
        return mean_db
    z = jax.random.normal(key, mean_db.shape, mean_db.dtype)
    return _lognormal_of_normal(z, mean_db, sigma_db)


def _lognormal_of_normal(z, mean_db, sigma_db: float):
    """Log-normal draws with mean ``mean_db`` (array, > 0 or all 0) and sd ``sigma_db``, from
    standard normal draws ``z`` (``mean_db``'s shape)."""
    if sigma_db == 0.0:
        return mean_db
    ratio = sigma_db**2 / mean_db**2
    m = jnp.log(mean_db) - 0.5 * jnp.log1p(ratio)  # = ln(mu^2 / sqrt(sigma^2 + mu^2))
    s = jnp.sqrt(jnp.log1p(ratio))
    return jnp.exp(m + s * z)


def rician_k_factor_db(
    key, shape, *, mean_db: float = units.RICIAN_K_DB,
    sigma_db: float = units.RICIAN_K_SIGMA_DB, dtype=None,
):
    """Per-link Rician K-factors, dB: ``N(mean_db, sigma_db^2)`` of the given shape (TR
    37.885 highway LOS, mu_K = 9 dB, sigma_K = 3.5 dB; ns-3 "V2V-Highway" LOS)."""
    dtype = dtype or jnp.result_type(float)
    return mean_db + sigma_db * jax.random.normal(key, shape, dtype)


def shadowing_db(key, shape, *, sigma_db: float = units.SHADOWING_SIGMA_DB, dtype=None):
    """Log-normal shadowing in dB: ``N(0, sigma_db^2)`` of the given shape."""
    dtype = dtype or jnp.result_type(float)
    return sigma_db * jax.random.normal(key, shape, dtype)


def fading_power(key, shape, *, k_factor_db=None, dtype=None):
    """Fast-fading power gain ``|h|^2`` with unit mean.

    ``k_factor_db=None`` gives Rayleigh (``|h|^2 ~ Exp(1)``); otherwise Rician with
    K = 10^(k/10): ``h = sqrt(K/(K+1)) + sqrt(1/(K+1)) CN(0, 1)``. ``k_factor_db`` may be
    an array broadcastable to ``shape`` (use ``-inf`` for Rayleigh entries).
    """
    dtype = dtype or jnp.result_type(float)
    return _fading_of_normal(jax.random.normal(key, (*shape, 2), dtype), k_factor_db)


def _fading_of_normal(z, k_factor_db=None):
    """:func:`fading_power` from its standard normal draws ``z`` ``[..., 2]`` (the real and
    imaginary parts of the scattered component, before their 1/sqrt(2))."""
    dtype = z.dtype
    z = z * jnp.sqrt(0.5).astype(dtype)
    if k_factor_db is None:
        return jnp.sum(z**2, axis=-1)
    k = units.db_to_linear(jnp.asarray(k_factor_db, dtype))
    los = jnp.sqrt(k / (k + 1.0))
    scat = jnp.sqrt(1.0 / (k + 1.0))
    re = los + scat * z[..., 0]
    im = scat * z[..., 1]
    return re**2 + im**2


# --- Blockage geometry ------------------------------------------------------------------


def to_box_frame(points, centre, heading_rad):
    """Points ``[..., 2]`` expressed in the frame of a box at ``centre`` ``[2]`` with heading."""
    return _rotate_into(points - centre, jnp.cos(heading_rad), jnp.sin(heading_rad))


def _rotate_into(d, cs, sn):
    """Offsets ``d [..., 2]`` from a box centre in the box's frame (cos, sin of its heading)."""
    return jnp.stack(_rotate_xy(d[..., 0], d[..., 1], cs, sn), axis=-1)


def _rotate_xy(dx, dy, cs, sn):
    """:func:`_rotate_into` on separate coordinate planes (broadcasting arrays)."""
    return cs * dx + sn * dy, -sn * dx + cs * dy


def segment_hits_box(p0, p1, centre, heading_rad, length_m, width_m):
    """Whether the segment p0 -> p1 meets a rotated rectangle (Liang-Barsky slab clipping).

    ``p0`` ``[2]`` (or broadcastable), ``p1`` ``[..., 2]``, ``centre`` ``[2]`` metres;
    ``heading_rad`` scalar; returns bool ``[...]`` (True also when p1 lies in the box). One
    box per call: batch boxes with ``jax.vmap``. Shared by the blockage test here and the
    ray casting of the perception sensor model.
    """
    cs, sn = jnp.cos(heading_rad), jnp.sin(heading_rad)
    a, b = p0 - centre, p1 - centre
    return _slab_clip_xy(*_rotate_xy(a[..., 0], a[..., 1], cs, sn),
                         *_rotate_xy(b[..., 0], b[..., 1], cs, sn), length_m, width_m)


def _slab_clip_xy(ax, ay, bx, by, length_m, width_m):
    """Liang-Barsky: whether the segment ``(ax, ay) -> (bx, by)`` (box frame, coordinates
    as broadcasting arrays) meets the box ``|x| <= length_m / 2, |y| <= width_m / 2``."""

    def slab(a, b, half):  # the segment's parameter interval inside |coordinate| <= half
        d = b - a
        flat = jnp.abs(d) < 1e-9  # segment parallel to the slab: inside it or never
        safe = jnp.where(flat, 1e-9, d)
        t1 = (-half - a) / safe
        t2 = (half - a) / safe
        inside = jnp.abs(a) <= half
        lo = jnp.where(flat, jnp.where(inside, -jnp.inf, jnp.inf), jnp.minimum(t1, t2))
        hi = jnp.where(flat, jnp.where(inside, jnp.inf, -jnp.inf), jnp.maximum(t1, t2))
        return lo, hi

    lo_x, hi_x = slab(ax, bx, 0.5 * length_m)
    lo_y, hi_y = slab(ay, by, 0.5 * width_m)
    t_in = jnp.maximum(jnp.maximum(lo_x, lo_y), 0.0)
    t_out = jnp.minimum(jnp.minimum(hi_x, hi_y), 1.0)
    return t_in <= t_out


def line_of_sight_blocked(geometry):
    """``[G, K]`` bool: another vehicle's box cuts the ego-collaborator line of sight.

    The ego and the collaborator themselves are excluded (antennas sit on their roofs).
    """
    return _blocked(geometry)


@cached_jit
def _blocked(geometry):
    # [G, K, V]: every link against every vehicle's box, on separate x and y planes (a
    # trailing axis of 2 keeps XLA from vectorising the clip: 4x slower).
    vxy, vhead = geometry.vehicle_xy_m, geometry.vehicle_heading_rad        # [G, V, 2], [G, V]
    cs, sn = jnp.cos(vhead)[:, None, :], jnp.sin(vhead)[:, None, :]          # [G, 1, V]
    cx, cy = vxy[:, None, :, 0], vxy[:, None, :, 1]                          # [G, 1, V]
    tgt = jnp.take_along_axis(vxy, geometry.cav_index[..., None], axis=1)    # [G, K, 2]

    def frame(px, py):  # offsets from each box centre, rotated into the box's frame
        return _rotate_xy(px - cx, py - cy, cs, sn)

    ax, ay = frame(vxy[:, None, 0:1, 0], vxy[:, None, 0:1, 1])              # ego  [G, 1, V]
    bx, by = frame(tgt[:, :, None, 0], tgt[:, :, None, 1])                  # link [G, K, V]
    hits = _slab_clip_xy(ax, ay, bx, by, geometry.vehicle_length_m, geometry.vehicle_width_m)
    vehicle = jnp.arange(vxy.shape[1])
    others = (vehicle != 0) & (vehicle != geometry.cav_index[..., None])     # [G, K, V]
    return jnp.any(hits & others, axis=-1)


# --- Fading and blockage models (one frozen description each) ------------------------


@dataclasses.dataclass(frozen=True)
class Fading:
    """A fast-fading model: ``power(z, k_db, blocked, d)`` is ``|h|^2`` (unit mean) from the
    link's standard normals ``z`` ``[..., 2]``, its K-factor draw in dB (None unless
    ``draws_k_factor``) and its blocked mask."""

    name: str
    summary: str
    power: Callable
    draws_k_factor: bool = False


@dataclasses.dataclass(frozen=True)
class Blockage:
    """An NLOSv blockage model: ``blocked(mask, u, d)`` is the blocked mask from the
    geometric test's ``mask`` (None unless ``geometric``), the link's uniform draw ``u``
    (None unless ``draws_uniform``) and its distance ``d``, m."""

    name: str
    summary: str
    blocked: Callable
    geometric: bool = False
    draws_uniform: bool = False


def _no_fading(z, k_db, blocked, d):
    return jnp.ones_like(d)


def _rayleigh(z, k_db, blocked, d):
    return _fading_of_normal(z)


def _rician(z, k_db, blocked, d):
    return _fading_of_normal(z, k_db)


def _auto_fading(z, k_db, blocked, d):  # Rician on LOS links, Rayleigh on NLOSv links
    return _fading_of_normal(z, jnp.where(blocked, -jnp.inf, k_db))


def _geometric(mask, u, d):
    return mask


def _probabilistic(mask, u, d):
    return u >= _los_probability(d)


def _never_blocked(mask, u, d):
    return jnp.zeros(d.shape, bool)


#: The fast-fading models (the sweep key ``fading``), by name.
FADINGS: Mapping[str, Fading] = MappingProxyType({f.name: f for f in (
    Fading("auto", "Rician K for LOS links, Rayleigh for NLOSv", _auto_fading,
           draws_k_factor=True),
    Fading("rayleigh", "Rayleigh on every link", _rayleigh),
    Fading("rician", "Rician with a per-link K on every link", _rician, draws_k_factor=True),
    Fading("none", "no fast fading (|h|^2 = 1)", _no_fading),
)})
#: The NLOSv blockage models (the sweep key ``blockage``), by name.
BLOCKAGES: Mapping[str, Blockage] = MappingProxyType({b.name: b for b in (
    Blockage("geometric", "NLOSv when another vehicle's box cuts the line of sight",
             _geometric, geometric=True),
    Blockage("probabilistic", "NLOSv with probability 1 - P_LOS(d)", _probabilistic,
             draws_uniform=True),
    Blockage("los", "never blocked", _never_blocked),
)})


# --- Composition ------------------------------------------------------------------------


def link_gain_linear(key, geometry, *, config: ChannelConfig = ChannelConfig()):
    """Linear power gain H of every ego <- collaborator link, ``[G, K]``.

    H = G_ant^2 * 10^(-(PL_LOS + A_NLOSv * blocked + X_shadow) / 10) * |h|^2, with
    blockage decided by ``config.blockage`` (TR 37.885 Sec. 6.2.1), A_NLOSv log-normal in
    the case the heights select (:func:`nlosv_loss_db`), and ``|h|^2`` by ``config.fading``
    (Rician with a per-link K from :func:`rician_k_factor_db` on LOS links). One draw of
    every random term per link. ``key`` a PRNG key; ``geometry`` a
    :class:`scjax.geometry.Geometry`.
    """
    blocked = line_of_sight_blocked(geometry) if BLOCKAGES[config.blockage].geometric else None
    return _link_gain(key, geometry.cav_distance_m, blocked, config)


def link_gain_from_distance(
    key, distance_m, blocked=None, *, config: ChannelConfig = ChannelConfig()
):
    """As :func:`link_gain_linear` for bare distances ``[...]`` m and an optional blocked mask.

    With ``config.blockage == "geometric"`` the mask is required; ``"probabilistic"``
    draws it from :func:`los_probability`; ``"los"`` ignores it.
    """
    v.check_positive("distance_m", distance_m)
    if BLOCKAGES[config.blockage].geometric and blocked is None:
        raise InputError("blocked must be given when config.blockage is 'geometric', got None")
    return _link_gain(key, distance_m, blocked, config)  # arrays go to the kernel as they are


@cached_jit(static_argnames=("config",))
def _link_gain(key, distance_m, blocked, config: ChannelConfig):
    d = jnp.maximum(distance_m, units.MIN_LINK_DISTANCE_M)
    z_nlos, z_shadow, z_fade, z_k, u_block = _link_draws(key, d.shape, d.dtype, config)
    blocked = BLOCKAGES[config.blockage].blocked(blocked, u_block, d)
    loss_db = _path_loss_db(d, config.fc_ghz)
    heights = dict(antenna_height_m=config.antenna_height_m,
                   vehicle_height_m=config.vehicle_height_m)
    nlosv_db = _lognormal_of_normal(z_nlos, nlosv_loss_mean_db(d, **heights),
                                    nlosv_loss_sigma_db(**heights))
    loss_db = loss_db + jnp.where(blocked, nlosv_db, 0.0)
    loss_db = loss_db + config.shadowing_sigma_db * z_shadow      # shadowing_db's draw
    fading = FADINGS[config.fading]
    k_db = (config.rician_k_db + config.k_factor_sigma_db * z_k  # rician_k_factor_db's
            if fading.draws_k_factor else None)
    fade = fading.power(z_fade, k_db, blocked, d)
    return units.db_to_linear(2.0 * config.antenna_gain_dbi - loss_db) * fade


def _link_draws(key, shape, dtype, config: ChannelConfig):
    """The link gain's random numbers for links of ``shape``: standard normals of the NLOSv
    loss, the shadowing, the fading (``[*shape, 2]``) and the K-factor, and the
    probabilistic blockage's uniforms (None unless ``config.blockage`` draws them).

    They are the draws of ``k_block, k_nlos, k_shadow, k_fade = jax.random.split(key,
    4)``, ``k_kfactor = jax.random.fold_in(k_fade, 1)`` and one ``jax.random.normal`` (or
    ``uniform``) per key, bit for bit, in three Threefry calls instead of six or seven: the
    draws from the four keys share one (each key's first ``2 L`` blocks; the fading takes
    all of them, the others the first ``L``), and ``k_kfactor`` is ``k_fade``'s block 1
    of that call (:mod:`scjax._random`)."""
    n = int(np.prod(shape, dtype=np.int64))
    width = _random.width_of(dtype)
    k1, k2 = _random.key_words(key)
    a1, a2 = _random.split(k1, k2, 4)                 # block, nlos, shadow, fade
    draws_uniform = BLOCKAGES[config.blockage].draws_uniform
    rows = (0, 1, 2, 3) if draws_uniform else (1, 2, 3)
    w1, w2 = _random.split(a1[np.array(rows)], a2[np.array(rows)], max(2 * n, 2))
    draw = dict(zip(rows, _random.words(w1, w2, width), strict=True))  # key -> [2 L] words

    def normal(words, *trailing):
        return _random.normal_from_bits(words).reshape(*shape, *trailing)

    fade_row = rows.index(3)
    z_k = normal(_random.bits(w1[fade_row, 1], w2[fade_row, 1], n, width))
    u_block = (_random.uniform_from_bits(draw[0][:n]).reshape(shape)
               if draws_uniform else None)
    return (normal(draw[1][:n]), normal(draw[2][:n]), normal(draw[3][:2 * n], 2), z_k,
            u_block)


# --- Capacity (Eq. 1) -------------------------------------------------------------------


def spectral_snr_hz(
    *,
    gain_linear,
    tx_power_mw,
    noise_psd_dbm_hz: float = units.THERMAL_NOISE_DBM_HZ,
    noise_figure_db: float = units.NOISE_FIGURE_DB,
):
    """``s = H P_T / rho_n`` in Hz: the SNR times the bandwidth, so C(b) = b log2(1 + s/b).

    NumPy/Python input is computed in NumPy (no XLA program), JAX input in ``jax.numpy``;
    the same IEEE operations, bit for bit.
    """
    v.check_nonnegative("gain_linear", gain_linear)
    v.check_nonnegative("tx_power_mw", tx_power_mw)
    v.check_finite("noise_psd_dbm_hz", noise_psd_dbm_hz)
    v.check_finite("noise_figure_db", noise_figure_db)
    rho = units.noise_psd_mw_hz(noise_psd_dbm_hz, noise_figure_db)
    if units._is_host(gain_linear, tx_power_mw, rho):
        gain = np.asarray(gain_linear, units._host_float(gain_linear))
        power = np.asarray(tx_power_mw, units._host_float(tx_power_mw))
        # Times the reciprocal rounded in rho's dtype: XLA's rewrite of a division by a
        # broadcast scalar, so the host path gives the JAX path's bits.
        with np.errstate(over="ignore", divide="ignore", invalid="ignore"):  # checked below
            snr = gain * power * (rho.dtype.type(1.0) / rho)
    else:
        snr = jnp.asarray(gain_linear) * jnp.asarray(tx_power_mw) / rho
    v.check_finite_output("spectral SNR gain_linear * tx_power_mw / noise PSD", snr,
                          inputs="gain_linear, tx_power_mw, noise_psd_dbm_hz, noise_figure_db")
    return snr


def _capacity(snr_hz, bandwidth_hz):
    if units._is_host(snr_hz, bandwidth_hz):
        dtype = units._host_float(snr_hz, bandwidth_hz)
        snr, b = np.asarray(snr_hz, dtype), np.asarray(bandwidth_hz, dtype)
        safe_b = np.where(b > 0, b, dtype.type(1.0))
        nats = units._host_exact(np.log1p, snr / safe_b, dtype)
        return np.where(b > 0, safe_b * nats / dtype.type(np.log(2.0)), dtype.type(0.0))
    b = jnp.asarray(bandwidth_hz)
    safe_b = jnp.where(b > 0, b, 1.0)
    return jnp.where(b > 0, safe_b * jnp.log1p(snr_hz / safe_b) / jnp.log(2.0), 0.0)


def capacity_bps(
    *,
    gain_linear,
    tx_power_mw,
    bandwidth_hz,
    noise_psd_dbm_hz: float = units.THERMAL_NOISE_DBM_HZ,
    noise_figure_db: float = units.NOISE_FIGURE_DB,
):
    """Shannon capacity over an arbitrary bandwidth share, bit/s: ``b log2(1 + H P / (rho b))``.

    ``bandwidth_hz`` >= 0 (a zero share carries nothing). Broadcasts its arguments.
    """
    v.check_nonnegative("bandwidth_hz", bandwidth_hz)
    snr = spectral_snr_hz(
        gain_linear=gain_linear,
        tx_power_mw=tx_power_mw,
        noise_psd_dbm_hz=noise_psd_dbm_hz,
        noise_figure_db=noise_figure_db,
    )
    return _capacity(snr, bandwidth_hz)


def subchannel_capacity_bps(
    *,
    gain_linear,
    tx_power_mw,
    bandwidth_hz,
    n_subchannels,
    noise_psd_dbm_hz: float = units.THERMAL_NOISE_DBM_HZ,
    noise_figure_db: float = units.NOISE_FIGURE_DB,
):
    """Eq. 1: ``SC = (W/N) log2(1 + H P_T / (rho_n W/N))``, bit/s.

    ``gain_linear`` linear power gain H (any shape), ``tx_power_mw`` P_T in mW,
    ``bandwidth_hz`` total W > 0, ``n_subchannels`` N >= 1, noise PSD rho_n = thermal PSD
    (dBm/Hz) plus the receiver noise figure (dB).
    """
    v.check_positive("bandwidth_hz", bandwidth_hz)
    n = v.check_int_range("n_subchannels", n_subchannels, 1, 1 << 20)
    return capacity_bps(
        gain_linear=gain_linear,
        tx_power_mw=tx_power_mw,
        bandwidth_hz=(np.asarray(bandwidth_hz, units._host_float(bandwidth_hz))
                      if units._is_host(bandwidth_hz) else jnp.asarray(bandwidth_hz)) / n,
        noise_psd_dbm_hz=noise_psd_dbm_hz,
        noise_figure_db=noise_figure_db,
    )
