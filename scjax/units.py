"""Physical constants, defaults with their sources, and dB <-> linear conversions.

Every constant the kernels use lives here, each with the document it comes from, so a
reader can audit the physics in one place.
"""

from __future__ import annotations

import jax.numpy as jnp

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
#: Shadowing decorrelation distance, m (TR 37.885 Table 6.2.1-1 and ns-3
#: ``ThreeGppV2vHighwayPropagationLossModel``: 25 m for highway). Kept for callers that
#: correlate shadowing over time; one sweep sample draws independent shadowing per link.
SHADOWING_DECORRELATION_M = 25.0
#: Rician K-factor of the highway LOS cluster model, dB (TR 37.885 Sec. 6.2.3, LOS K = 9 dB).
RICIAN_K_DB = 9.0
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
#: Antenna height above the road, m (TR 37.885: 1.5 m for passenger cars).
ANTENNA_HEIGHT_M = 1.5
#: Speed range of every vehicle, km/h (SmartCooper Sec. V-C: 0-50 km/h).
SPEED_MAX_KMH = 50.0

KMH_TO_MPS = 1000.0 / 3600.0


def db_to_linear(x_db):
    """Power ratio in dB -> linear (``10 ** (x / 10)``)."""
    return jnp.power(10.0, jnp.asarray(x_db) / 10.0)


def linear_to_db(x_linear):
    """Linear power ratio -> dB (``10 log10 x``)."""
    return 10.0 * jnp.log10(jnp.asarray(x_linear))


def dbm_to_mw(x_dbm):
    """Power in dBm -> mW."""
    return db_to_linear(x_dbm)


def mw_to_dbm(x_mw):
    """Power in mW -> dBm."""
    return linear_to_db(x_mw)


def noise_psd_mw_hz(noise_psd_dbm_hz=THERMAL_NOISE_DBM_HZ, noise_figure_db=NOISE_FIGURE_DB):
    """Effective receiver noise PSD rho_n of Eq. 1 in mW/Hz (thermal PSD times noise figure)."""
    return dbm_to_mw(jnp.asarray(noise_psd_dbm_hz) + jnp.asarray(noise_figure_db))
