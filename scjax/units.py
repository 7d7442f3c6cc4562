"""Physical constants, defaults with their sources, and dB <-> linear conversions.

Every physical constant and every radio and scene default the kernels use lives here,
each with the document it comes from, so a reader can audit the physics in one place.
Two kinds of number stay next to the code that uses them, with their source cited there:
the coefficients of a published formula (TR 37.885's ``32.4 + 20 log10 d``, the NLOSv
table in :mod:`scjax.channel`) and the judger's thresholds from the paper
(:mod:`scjax.judger`).

The conversions compute in NumPy when no argument is a JAX array (Python or NumPy input:
no XLA program is compiled) and in ``jax.numpy`` otherwise (JAX arrays, tracers), with the
dtype the JAX path gives (float32 unless ``jax_enable_x64``). Both paths evaluate the same
expression; a transcendental step on the host is evaluated in float64 and rounded once,
so it agrees with XLA's float32 one to 1 ulp.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

# --- Radio -------------------------------------------------------------------------
#: Carrier frequency of C-V2X in the ITS band, GHz (3GPP TR 37.885, Sec. 6.1: 5.9 GHz).
CARRIER_GHZ = 5.9
#: Thermal noise power spectral density at 290 K, dBm/Hz (k T = -173.98 dBm/Hz).
THERMAL_NOISE_DBM_HZ = -174.0
#: Receiver noise figure, dB (3GPP TR 37.885 Table A.1-1 evaluation assumptions; WiLabV2Xsim).
NOISE_FIGURE_DB = 9.0
#: Antenna gain used when a caller asks for "typical" gains, dBi (TR 37.885 Table A.1-1).
ANTENNA_GAIN_DBI = 3.0
#: Log-normal shadowing standard deviation for highway LOS and NLOSv, dB (TR 37.885 Table 6.2.1-1).
SHADOWING_SIGMA_DB = 3.0
#: Shadowing decorrelation distances of LOS and NLOSv links, m (TR 37.885 Table 6.2.3-1,
#: as ns-3's ``ThreeGppV2vHighwayPropagationLossModel`` applies them: the highway class
#: inherits ``GetShadowingCorrelationDistance`` of ``ThreeGppV2vUrbanPropagationLossModel``,
#: 10 m LOS and 13 m NLOSv/NLOS; WiLabV2Xsim uses 25 m on highways). Kept for callers that
#: correlate shadowing over time; one sweep sample draws independent shadowing per link.
SHADOWING_DECORRELATION_LOS_M = 10.0
SHADOWING_DECORRELATION_NLOSV_M = 13.0
#: Rician K-factor of highway LOS links: mean and standard deviation of K in dB (TR 37.885
#: Table 6.2.3-1 "V2V highway" LOS, via TR 38.901 Table 7.5-6 fields mu_K / sigma_K; ns-3
#: ``ThreeGppChannelModel`` "V2V-Highway" LOS: ``m_uK = 9``, ``m_sigK = 3.5``).
RICIAN_K_DB = 9.0
RICIAN_K_SIGMA_DB = 3.5
#: Default total bandwidth, Hz (SmartCooper Sec. V-C: W = 200 MHz).
BANDWIDTH_HZ = 200e6
#: Default per-CAV transmit power, mW (SmartCooper Sec. V-C: P_T = 8 mW).
TX_POWER_MW = 8.0
#: Default number of OFDM sub-channels (SmartCooper Sec. V-C: "the upper bound of N is 3").
N_SUBCHANNELS = 3

# --- Sensing and data volume -------------------------------------------------------
#: OpenCOOD's communication range, m (``COM_RANGE = 70``); SmartCooper: "sensing coverage
#: of up to 70 m". scjax reads it as the MCSC radius d_max (see ``D_MAX_M``).
COM_RANGE_M = 70.0
#: Default MCSC radius d_max, m: the maximum collaborative sensing coverage (= 70 m above).
D_MAX_M = 70.0
#: Default single-CAV sensing radius d_single, m: d_max / 2, so the judger's distance
#: condition ``D > 0.5 d_max`` reads "the collaborator sits outside the ego's own disk".
D_SINGLE_M = 35.0
#: Default collaborator pool radius, m: every vehicle whose sensing disk reaches into the
#: MCSC, d_max + d_single, so all four cases of Fig. 2 (up to "entirely out of MCSC")
#: occur. C-V2X sidelinks reach well beyond it (TR 37.885 evaluates highway links to 320 m+).
COLLABORATOR_RANGE_M = D_MAX_M + D_SINGLE_M
#: Camera frame volume of one CAV: 4 RGB cameras x 800 x 600 x 24 bit (OPV2V rig), bit.
FRAME_BITS = 4 * 800 * 600 * 24.0
#: Frame interval of the OPV2V sensors, s (10 Hz); used as the latency budget of Eq. 2.
FRAME_INTERVAL_S = 0.1

# --- Highway (SmartCooper Sec. V-C: bilateral highway, 3 lanes each direction) ---------
LANE_WIDTH_M = 3.5
N_LANES_PER_DIRECTION = 3
VEHICLE_LENGTH_M = 4.5
VEHICLE_WIDTH_M = 1.9
#: Antenna height above the road, m (TR 37.885 Sec. 6.1.2: 1.5 m for passenger cars).
ANTENNA_HEIGHT_M = 1.5
#: Height of the scene's vehicles, the blockers of an NLOSv link, m (TR 37.885 Table
#: 6.1.2-1, vehicle types 1 and 2: 1.6 m; ns-3 ``ThreeGppV2vUrbanPropagationLossModel``
#: uses the same 1.6 m blocker for every non-truck vehicle).
VEHICLE_HEIGHT_M = 1.6
#: Highway section sampled around the ego, m, and vehicles per lane on it: one vehicle per
#: 33 m, close to TR 37.885 Sec. 6.1.2's highway drop (2.5 s headway at 50 km/h, ~35 m).
ROAD_LENGTH_M = 400.0
VEHICLES_PER_LANE = 12
#: Least bumper-to-bumper gap between vehicles in a lane, m (stopped traffic).
MIN_GAP_M = 2.0
#: Speed range of every vehicle, km/h (SmartCooper Sec. V-C: 0-50 km/h).
SPEED_MAX_KMH = 50.0

KMH_TO_MPS = 1000.0 / 3600.0
#: Shortest link the channel model is evaluated at, m: TR 37.885's path loss is specified
#: from a few metres up, so shorter (overlapping) distances are clamped to this.
MIN_LINK_DISTANCE_M = 1.0

__all__ = [
    "ANTENNA_GAIN_DBI",
    "ANTENNA_HEIGHT_M",
    "BANDWIDTH_HZ",
    "CARRIER_GHZ",
    "COLLABORATOR_RANGE_M",
    "COM_RANGE_M",
    "D_MAX_M",
    "D_SINGLE_M",
    "FRAME_BITS",
    "FRAME_INTERVAL_S",
    "KMH_TO_MPS",
    "LANE_WIDTH_M",
    "MIN_GAP_M",
    "MIN_LINK_DISTANCE_M",
    "NOISE_FIGURE_DB",
    "N_LANES_PER_DIRECTION",
    "N_SUBCHANNELS",
    "RICIAN_K_DB",
    "RICIAN_K_SIGMA_DB",
    "ROAD_LENGTH_M",
    "SHADOWING_DECORRELATION_LOS_M",
    "SHADOWING_DECORRELATION_NLOSV_M",
    "SHADOWING_SIGMA_DB",
    "SPEED_MAX_KMH",
    "THERMAL_NOISE_DBM_HZ",
    "TX_POWER_MW",
    "VEHICLES_PER_LANE",
    "VEHICLE_HEIGHT_M",
    "VEHICLE_LENGTH_M",
    "VEHICLE_WIDTH_M",
    "db_to_linear",
    "dbm_to_mw",
    "linear_to_db",
    "mw_to_dbm",
    "noise_psd_mw_hz",
]


# --- Host (NumPy) or device (jax.numpy) evaluation -----------------------------------


def _is_host(*values) -> bool:
    """True when no argument is a JAX array or tracer: compute in NumPy, compile nothing."""
    return not any(isinstance(x, jax.Array) for x in values)


def _host_float(*values) -> np.dtype:
    """The floating dtype ``jax.numpy`` arithmetic with a Python float gives these values
    (float32 for float32/float64/int input unless ``jax_enable_x64``)."""
    values = [x if np.isscalar(x) or hasattr(x, "dtype") else np.asarray(x) for x in values]
    return np.dtype(jnp.result_type(*values, float))


def _host_exact(fn, x, dtype):
    """``fn`` (a NumPy ufunc) of ``x`` evaluated in float64 and rounded once to ``dtype``."""
    return fn(np.asarray(x, np.float64)).astype(dtype)


def db_to_linear(x_db):
    """Power ratio in dB -> linear (``10 ** (x / 10)``)."""
    # x * 0.1 rather than x / 10: XLA rewrites a division by a constant into that product,
    # so writing it out gives the host path the JAX path's rounding.
    if _is_host(x_db):
        dtype = _host_float(x_db)
        y = np.asarray(x_db, dtype) * dtype.type(0.1)
        return _host_exact(lambda t: np.power(10.0, t), y, dtype)
    return jnp.power(10.0, jnp.asarray(x_db) * 0.1)


def linear_to_db(x_linear):
    """Linear power ratio -> dB (``10 log10 x``)."""
    if _is_host(x_linear):
        dtype = _host_float(x_linear)
        return dtype.type(10) * _host_exact(np.log10, np.asarray(x_linear, dtype), dtype)
    return 10.0 * jnp.log10(jnp.asarray(x_linear))


def dbm_to_mw(x_dbm):
    """Power in dBm -> mW."""
    return db_to_linear(x_dbm)


def mw_to_dbm(x_mw):
    """Power in mW -> dBm."""
    return linear_to_db(x_mw)


def noise_psd_mw_hz(noise_psd_dbm_hz=THERMAL_NOISE_DBM_HZ, noise_figure_db=NOISE_FIGURE_DB):
    """Effective receiver noise PSD rho_n of Eq. 1 in mW/Hz (thermal PSD times noise figure)."""
    if _is_host(noise_psd_dbm_hz, noise_figure_db):
        dtype = _host_float(noise_psd_dbm_hz, noise_figure_db)
        return dbm_to_mw(np.asarray(noise_psd_dbm_hz, dtype) + np.asarray(noise_figure_db, dtype))
    return dbm_to_mw(jnp.asarray(noise_psd_dbm_hz) + jnp.asarray(noise_figure_db))
