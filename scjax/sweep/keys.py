"""The sweep's keys: name, unit, default, parser and meaning of every setting, and the
typed settings object the stages receive.

A key's value arrives either as command-line text (``power=8``) or as a TOML value from a
sweep file (``power = 8``); :meth:`Key.parse` turns both into one canonical Python value
and raises :class:`~scjax.errors.InputError` with a one-line message that names the key
and the value. Defaults follow SmartCooper Sec. V-C (200 MHz, 8 mW, at most 3
sub-channels, 3- and 4-CAV scenes, thresholds 0.4 / 0.3 at 0.5 d_max) and the constants
with sources in :mod:`scjax.units`.

Each key also declares, once:

* ``field``: its name in :class:`Settings`, with its SI unit (``bandwidth`` ->
  ``bandwidth_hz``, ``frame_interval`` -> ``frame_interval_s``; the power stays in mW as
  ``tx_power_mw``). A stage receives the value under that name, converted once
  (``to_si``), and passes it on under the same name (``allocate(tx_power_mw=...)``).
* ``stages``: every stage that reads it (:data:`STAGES`). A stage is handed
  :meth:`Settings.view` of its own stages, which holds only the keys declared for them
  (reading any other is an ``AttributeError``); the scene cache is keyed by that view, and
  which keys change a product's numbers follows from the stages the product runs.
* ``column``: its column name in result tables (the unit of the value as typed).

Every numeric key has a physical range (:class:`Range`, shown by ``--help``); a value
outside it is refused when it is parsed, before any work, with the key and the range in
the message. Numbers are ASCII (``8``, ``0.5``, ``1e-3``): full-width or other scripts'
digits, ``1_000``, ``nan`` and ``inf`` are refused.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
import math
import re
from collections.abc import Callable, Mapping
from typing import Any

from scjax import ap_table, channel, coverage, delivery, geometry, judger, units
from scjax.allocation import ALLOCATION_DEFAULT, ALLOCATION_READINGS, SOLVERS
from scjax.ap_table.table import CLAMP_LATENCY
from scjax.errors import InputError
from scjax.readings import Judger, Readings
from scjax.sweep._format import format_value
from scjax.sweep.stats import BLOCKS_ABOVE, BOOTSTRAP_BLOCKS

MAX_CAVS = geometry.MAX_CAVS  # counting the ego
# The models' own defaults, so that a sweep without overrides runs the models as shipped.
_HIGHWAY = geometry.HighwayConfig()
_CHANNEL = channel.ChannelConfig()
_TIMING = delivery.Timing()
_MC_SAMPLES = inspect.signature(coverage.coverage_scores).parameters["coverage_samples"].default


@dataclasses.dataclass(frozen=True)
class Key:
    """One sweep setting.

    Attributes:
        name: the key as typed on the command line.
        default: canonical default value.
        unit: unit of the value as typed ("" for counts and names).
        help: one-line meaning.
        parse_one: text or TOML value -> canonical value (raises ``ValueError`` with a
            reason, which :meth:`parse` turns into an ``InputError`` naming the key).
        column: the key's column name in result tables (units in the name).
        field: the key's attribute in :class:`Settings`, in SI units (the name the stages
            and kernels receive it under).
        stages: the stages that read it (keys of :data:`STAGES`).
        to_si: factor from the unit as typed to the field's unit (``MHz -> Hz``: 1e6).
    """

    name: str
    default: Any
    unit: str
    help: str
    parse_one: Callable[[Any], Any]
    column: str
    field: str
    stages: frozenset[str]
    to_si: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "stages", frozenset(self.stages))
        unknown = self.stages - set(STAGES)
        if not self.stages or unknown:
            raise ValueError(f"key {self.name}: stages {sorted(self.stages)} (known: {list(STAGES)})")

    def si_value(self, value: Any) -> Any:
        """The canonical value (unit as typed) in the field's SI unit."""
        return value if self.to_si == 1.0 else value * self.to_si

    def parse(self, value: Any) -> Any:
        text = _cut(value if isinstance(value, str) else _toml_text(value))
        if isinstance(value, str) and value.strip() == "":
            raise InputError(f"{self.name}={value}: empty value")
        try:
            return self.parse_one(value)
        except ValueError as exc:
            unit = f" ({self.unit})" if self.unit else ""
            raise InputError(f"{self.name}={text}: {exc}{unit}") from None

    def describe_default(self) -> str:
        return format_value(self.default)

    @property
    def range(self) -> Range | None:
        """The physical range of a numeric key (None for names, switches, scene mixes)."""
        return self.parse_one if isinstance(self.parse_one, Range) else None


def _toml_text(value) -> str:
    if isinstance(value, bool):
        return str(value).lower()
    return str(value)


# --- Parsers --------------------------------------------------------------------------


_MESSAGE_VALUE_CHARS = 40
_ASCII_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?", re.ASCII)
_NON_FINITE = re.compile(r"[+-]?(?:nan|inf|infinity)", re.IGNORECASE)


def _cut(text: str) -> str:
    """A value as echoed in a message: at most about 40 characters."""
    text = str(text)
    if len(text) <= _MESSAGE_VALUE_CHARS:
        return text
    return f"{text[:24]}...({len(text)} characters)"


def _number(value) -> float:
    """A finite float from a TOML number or ASCII text (``8``, ``-0.5``, ``1e-3``)."""
    if isinstance(value, bool):
        raise ValueError("not a number")
    if isinstance(value, int | float):
        try:
            x = float(value)
        except OverflowError:  # a TOML integer beyond any float
            raise ValueError("must be a finite number") from None
    else:
        text = str(value).strip()
        if _NON_FINITE.fullmatch(text):
            raise ValueError("must be a finite number")
        if not _ASCII_NUMBER.fullmatch(text):
            raise ValueError("not a number (ASCII digits, e.g. 8, 0.5 or 1e-3)")
        x = float(text)
    if not math.isfinite(x):
        raise ValueError("must be a finite number")
    return x


def _g(x: float) -> str:
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


@dataclasses.dataclass(frozen=True)
class Range:
    """The physical range of a numeric key, and its parser.

    Attributes:
        low, high: the bounds, in the key's unit as typed.
        integer: the value is a count (an integer; ``1e3`` is read as 1000).
        low_open: ``low`` itself is excluded (a quantity that must be > 0, ...).
        high_open: ``high`` itself is excluded.
        why: where the bounds come from (shown by ``--help`` with the key).
    """

    low: float
    high: float
    integer: bool = False
    low_open: bool = False
    high_open: bool = False
    why: str = ""

    def text(self) -> str:
        lo, hi = ("(" if self.low_open else "["), (")" if self.high_open else "]")
        return f"{lo}{_g(self.low)}, {_g(self.high)}{hi}"

    def __call__(self, value):
        if self.integer:
            if isinstance(value, bool):
                raise ValueError(f"must be an integer in {self.text()}")
            if isinstance(value, int):
                x = value
            else:
                try:
                    f = _number(value)
                except ValueError as exc:
                    if "finite" in str(exc):  # nan, inf, or more digits than a float holds
                        raise ValueError(f"must be an integer in {self.text()}") from None
                    raise
                if not f.is_integer():
                    raise ValueError(f"must be an integer in {self.text()}")
                x = int(f)
        else:
            x = _number(value)
        below = x <= self.low if self.low_open else x < self.low
        above = x >= self.high if self.high_open else x > self.high
        if below or above:
            if self.integer:
                raise ValueError(f"must be an integer in {self.text()}")
            if x <= 0 and (self.low > 0 or (self.low == 0 and self.low_open)):
                raise ValueError(f"must be > 0, in {self.text()}")
            raise ValueError(f"must be in {self.text()}")
        return x


def _real(low: float, high: float, why: str = "", *, low_open=False, high_open=False) -> Range:
    return Range(float(low), float(high), low_open=low_open, high_open=high_open, why=why)


def _integer(low: int, high: int, why: str = "") -> Range:
    return Range(low, high, integer=True, why=why)


def _unit_interval(why: str = "") -> Range:
    return _real(0.0, 1.0, why)


def _choice(*options: str):
    def parse(value) -> str:
        s = str(value).strip()
        if s not in options:
            raise ValueError(f"must be one of {', '.join(options)}")
        return s

    return parse


def _boolean(value) -> bool:
    if isinstance(value, bool):
        return value
    s = str(value).strip().lower()
    if s in ("true", "yes", "1", "on"):
        return True
    if s in ("false", "no", "0", "off"):
        return False
    raise ValueError("must be true or false")


def _scene_mix(value) -> tuple[int, ...]:
    """``"3+4"`` -> ``(3, 4)``: the scene sizes a setting mixes in equal shares."""
    if isinstance(value, int) and not isinstance(value, bool):
        parts = [value]
    else:
        text = str(value).strip()
        items = text.split("+")
        if any(item.strip() == "" for item in items):
            raise ValueError("empty item in a scene mix (write e.g. 3+4)")
        try:
            parts = [_integer(1, MAX_CAVS)(item.strip()) for item in items]
        except ValueError:
            raise ValueError(f"must be CAV counts in [1, {MAX_CAVS}] joined by + (e.g. 3+4)") from None
    if not all(1 <= p <= MAX_CAVS for p in parts):
        raise ValueError(f"must be CAV counts in [1, {MAX_CAVS}] joined by + (e.g. 3+4)")
    if len(set(parts)) != len(parts):
        raise ValueError("repeats a scene size")
    return tuple(sorted(parts))


def _ap_table(value) -> str:
    s = str(value).strip()
    if not s:
        raise ValueError("empty value")
    return s


# --- The keys -------------------------------------------------------------------------

#: The stages a key can feed; a key declares every stage that reads it (``Key.stages``),
#: and a product of the sweep is a union of stages (``Product.stages``, scjax.sweep.products).
STAGES = {
    "sampling": "how many scenes of which sizes, streamed in which chunks",
    "scene": "the cached scene chunk: positions, coverage scores, normalised scores",
    "channel": "the cached scene chunk's link gains",
    "judger": "the judger's keep mask",
    "allocation": "the schemes' allocation: shares, capacity, Eq. 2's budget",
    "delivery": "what each link sends, its transmit time, its data age at fusion, whether "
                "it is fused (scjax.delivery)",
    "ap_table": "the AP table join",
    "bootstrap": "the confidence intervals of the mean AP",
    "min_bandwidth": "the minimum bandwidth per geometry and its statistic",
    "score_curve": "the closed-form score curve of the score figure",
}
#: The stages the cached scene chunk is computed from (its cache key is their fields).
SCENE_STAGES = ("scene", "channel")

_RADIO = frozenset({"allocation", "min_bandwidth"})
_FRAME = _RADIO | {"delivery"}

KEYS: dict[str, Key] = {
    k.name: k
    for k in (
        Key("power", units.TX_POWER_MW, "mW", "transmit power of every CAV",
            _real(1e-3, 1e4, "-30 to 40 dBm; C-V2X UEs send at most 23 dBm, TS 36.101 power "
                  "class 3"), "power_mw",
            field="tx_power_mw", stages=_RADIO),
        Key("bandwidth", units.BANDWIDTH_HZ / 1e6, "MHz", "total bandwidth W shared by the links",
            _real(1e-3, 1e4, "1 kHz to 10 GHz"), "bandwidth_mhz", field="bandwidth_hz", to_si=1e6, stages={"allocation"}),
        Key("geometries", 10_000, "", "highway geometries per setting (split equally over the scene mix)",
            _integer(1, 100_000_000), "geometries", field="n_geometries", stages={"sampling"}),
        Key("seed", 0, "", "seed of every random draw (geometries, channel, Monte Carlo, bootstrap)",
            _integer(0, 2**31 - 1), "seed", field="seed", stages={"scene", "bootstrap"}),
        Key("n_cavs", (3, 4), "", "scene mix: CAVs per scene counting the ego, joined by + "
            "(3+4 = half 3-CAV, half 4-CAV scenes)", _scene_mix, "n_cavs", field="n_cavs",
            stages={"sampling"}),
        Key("subchannels", units.N_SUBCHANNELS, "", "OFDM sub-channels N (upper bound, Eq. 1)",
            _integer(1, 64), "subchannels", field="n_subchannels", stages={"allocation"}),
        Key("threshold_3cav", judger.THRESHOLD_3CAV, "", "judger score threshold in 3-CAV scenes", _unit_interval("a normalised score"),
            "threshold_3cav", field="threshold_3cav", stages={"judger"}),
        Key("threshold_4cav", judger.THRESHOLD_4CAV, "", "judger score threshold in 4-CAV scenes", _unit_interval("a normalised score"),
            "threshold_4cav", field="threshold_4cav", stages={"judger"}),
        Key("distance_factor", judger.DISTANCE_FACTOR, "", "judger drops only beyond distance_factor * d_max",
            _unit_interval("a fraction of d_max"), "distance_factor", field="distance_factor", stages={"judger"}),
        Key("d_single", units.D_SINGLE_M, "m", "sensing radius of one CAV",
            _real(0.1, 1000, "camera and lidar ranges are 10-300 m"), "d_single_m",
            field="d_single_m", stages={"scene", "score_curve"}),
        Key("d_max", units.D_MAX_M, "m", "maximum collaborative sensing coverage (MCSC) radius",
            _real(0.1, 2000, f"up to 5 highway sections of {_HIGHWAY.road_length_m:g} m"),
            "d_max_m", field="d_max_m", stages={"scene", "judger", "score_curve"}),
        Key("normalisation", "disk", "", "score normalisation of the judger: disk, peak or peer",
            _choice(*judger.NORMALISATIONS), "normalisation", field="normalisation",
            stages={"scene", "score_curve"}),
        Key("coverage", "mc", "", "coverage scores: mc (Monte Carlo) or exact (closed form)",
            _choice(*coverage.METHODS), "coverage", field="coverage", stages={"scene"}),
        Key("coverage_samples", _MC_SAMPLES, "", "Monte Carlo points per collaborator",
            _integer(32, 1 << 20), "coverage_samples", field="coverage_samples", stages={"scene"}),
        Key("ap_table", "default", "", "AP lookup table: default, pose_noise or "
            "pose_noise_strong (shipped; Gaussian localisation error on every collaborator's pose: "
            "pose_noise OpenCOOD's 0.2 m / 0.2 deg, pose_noise_strong 0.6 m / 0.6 deg) or a path",
            _ap_table, "ap_table", field="ap_table", stages={"ap_table"}),
        Key("ap_convention", "opencood", "", "AP convention of the table's cells: opencood "
            "(each frame's detections in score order, frames concatenated: OpenCOOD's eval.yaml, "
            "what the OPV2V literature reports) or global (sorted across frames)",
            _choice(*ap_table.CONVENTIONS), "ap_convention", field="ap_convention",
            stages={"ap_table"}),
        Key("clamp_latency", CLAMP_LATENCY, "", "data ages beyond the AP table's largest count as that "
            "one (false: such a setting fails)", _boolean, "clamp_latency", field="clamp_latency",
            stages={"ap_table"}),
        Key("frame", units.FRAME_BITS / 1e6, "Mbit", "raw camera frame volume V of one CAV",
            _real(1e-6, 1e6, "1 bit to 1 Tbit"), "frame_mbit", field="frame_bits", to_si=1e6,
            stages=_FRAME),
        Key("processing_latency", 1e3 * _TIMING.processing_latency_s, "ms",
            "processing latency L added to every collaborator's airtime before its age is read "
            "(capture, encode, decode, feature backbone; V2X-ViT's noisy setting: 10 ms "
            "backbone delay)", _real(0, 1e3 * delivery.MAX_LATENCY_S, "0-1000 ms: ten frames"),
            "processing_latency_ms", field="processing_latency_s", to_si=1e-3,
            stages={"delivery"}),
        Key("latency_jitter", 1e3 * _TIMING.latency_jitter_s, "ms",
            "latency jitter J: each link's latency is L + U(0, J), drawn from its chunk's key "
            "(OpenCOOD's 'real' asynchronous mode)",
            _real(0, 1e3 * delivery.MAX_LATENCY_S, "0-1000 ms: ten frames"),
            "latency_jitter_ms", field="latency_jitter_s", to_si=1e-3, stages={"delivery"}),
        Key("age_charge", _TIMING.charge.name, "", "which bits the airtime is charged "
            "for: budget (the whole Eq. 2 budget alpha V: the paper's encoder, whose "
            "compression ratio is alpha*, Sec. III-B) or sent (the bits the stand-in codec "
            "sends)", _choice(*delivery.AGE_CHARGES), "age_charge", field="age_charge",
            stages={"delivery"}),
        Key("frame_interval", units.FRAME_INTERVAL_S * 1e3, "ms",
            "frame interval T, the latency budget of Eq. 2",
            _real(0.01, 1e5, "10 us to 100 s"), "frame_interval_ms",
            field="frame_interval_s", to_si=1e-3, stages=_FRAME),
        Key("age", _TIMING.age.name, "", "data age of a delivered frame: frames (OpenCOOD's convention: "
            "ready within the interval, t + L <= T, = age 0, else ceil((t + L)/T) - 1 whole "
            "frames) or continuous (the delay t + L itself)", _choice(*delivery.AGE_READINGS), "age",
            field="age", stages={"delivery"}),
        Key("late", _TIMING.late.name, "", "a frame ready after its interval (t + L > T): stale (fused "
            "at its age) or drop (not fused)", _choice(*delivery.LATE_READINGS), "late", field="late",
            stages={"delivery"}),
        Key("adjuster", _TIMING.adjuster.name, "", "compression budget: fill (Eq. 2, alpha* = min(1, C T / V), "
            "the paper's), deadline (beyond the paper: alpha = min(1, C (T - L - J) / V), ready "
            "within the interval whatever the processing latency) or rd (beyond the paper: the "
            "budget among alpha* and the AP table's alpha grid, 1 included, with the best "
            "single-link AP@0.7 at the age its bits imply)",
            _choice(*delivery.ADJUSTERS), "adjuster", field="adjuster", stages={"delivery"}),
        Key("allocation", ALLOCATION_DEFAULT, "", "C-AOL's and SmartCooper's band split: equal (Eq. 1 as "
            "written, W/n to each of n transmitting collaborators) or weighted (importance-"
            "weighted sum rate)", _choice(*ALLOCATION_READINGS), "allocation",
            field="allocation", stages=_RADIO),
        Key("noise_psd", units.THERMAL_NOISE_DBM_HZ, "dBm/Hz", "thermal noise PSD",
            _real(-200, -100, "kT: -174 dBm/Hz at 290 K, -200 at 0.7 K"),
            "noise_psd_dbm_hz", field="noise_psd_dbm_hz", stages=_RADIO),
        Key("noise_figure", units.NOISE_FIGURE_DB, "dB", "receiver noise figure",
            _real(0, 30, "receivers: 2-15 dB"),
            "noise_figure_db", field="noise_figure_db", stages=_RADIO),
        Key("fading", _CHANNEL.fading, "", "fast fading: auto (Rician LOS, Rayleigh NLOSv), rayleigh, "
            "rician or none", _choice(*channel.FADINGS), "fading",
            field="fading", stages={"channel"}),
        Key("blockage", _CHANNEL.blockage, "", "NLOSv blockage: geometric, probabilistic or los",
            _choice(*channel.BLOCKAGES), "blockage", field="blockage",
            stages={"channel"}),
        Key("shadowing", _CHANNEL.shadowing_sigma_db, "dB", "log-normal shadowing std",
            _real(0, 30, "TR 37.885: 3-4.5 dB"), "shadowing_db", field="shadowing_sigma_db", stages={"channel"}),
        Key("antenna_gain", _CHANNEL.antenna_gain_dbi, "dBi", "gain of each antenna",
            _real(-30, 30, "vehicular antennas: -5 to 10 dBi"),
            "antenna_gain_dbi", field="antenna_gain_dbi", stages={"channel"}),
        Key("antenna_height", _CHANNEL.antenna_height_m, "m", "antenna height of every CAV; "
            "with vehicle_height it picks TR 37.885's NLOSv case",
            _real(0.1, 20, "cars 1.5 m, trucks up to 4 m"), "antenna_height_m",
            field="antenna_height_m", stages={"channel"}),
        Key("vehicle_height", _CHANNEL.vehicle_height_m, "m", "height of the blocking vehicles "
            "(the scene's cars)",
            _real(0.1, 20, "cars 1.6 m, trucks up to 4 m"), "vehicle_height_m", field="vehicle_height_m",
            stages={"channel"}),
        Key("k_factor_sigma", _CHANNEL.k_factor_sigma_db, "dB", "spread of the Rician K-factor "
            "around its 9 dB mean (LOS links)",
            _real(0, 20, "TR 37.885: 3.5 dB"), "k_factor_sigma_db",
            field="k_factor_sigma_db", stages={"channel"}),
        Key("vehicles_per_lane", _HIGHWAY.vehicles_per_lane, "",
            f"vehicles per lane on the {_HIGHWAY.road_length_m:g} m highway section",
            _integer(1, 60), "vehicles_per_lane", field="vehicles_per_lane", stages={"scene"}),
        Key("collaborator_range", _HIGHWAY.collaborator_range_m, "m", "collaborators are drawn "
            "among the vehicles within this distance of the ego (default d_max + d_single)",
            _real(0.1, 1e4, "beyond the section's length every vehicle is in range"),
            "collaborator_range_m", field="collaborator_range_m", stages={"scene"}),
        Key("joint_power", False, "", "allocate power jointly with bandwidth (true/false)",
            _boolean, "joint_power", field="joint_power", stages={"allocation"}),
        Key("solver", "jax", "", "allocation solver: jax (batched) or cvxpy (reference)",
            _choice(*SOLVERS), "solver", field="solver", stages=_RADIO),
        Key("alpha_target", 1.0, "", "compression ratio a link must reach for the minimum "
            "bandwidth (1 = full-quality data)",
            _real(0, 1, "a compression ratio", low_open=True), "alpha_target",
            field="alpha_target", stages={"min_bandwidth"}),
        Key("min_bandwidth_quantile", 0.5, "", "statistic of the minimum bandwidth: this "
            "quantile over the geometries where every fused link can reach the target (0.5: "
            "the median; the infeasible share is reported beside, never ranked)",
            _real(0, 1, "a quantile", low_open=True),
            "min_bandwidth_quantile", field="min_bandwidth_quantile", stages={"min_bandwidth"}),
        Key("bootstrap", 1000, "", "bootstrap resamples for the confidence intervals",
            _integer(10, 100_000), "bootstrap", field="bootstrap_resamples", stages={"bootstrap"}),
        Key("ci", 0.95, "", "confidence level of the bootstrap intervals",
            _real(0, 1, "a probability", low_open=True, high_open=True), "ci",
            field="ci_level", stages={"bootstrap"}),
        Key("bootstrap_blocks_above", BLOCKS_ABOVE, "", "above this many geometries a "
            f"setting's bootstrap resamples {BOOTSTRAP_BLOCKS} blocks of them (0: always)",
            _integer(0, 100_000_000), "bootstrap_blocks_above",
            field="bootstrap_blocks_above", stages={"bootstrap"}),
        Key("chunk", 16_384, "", "geometries per streamed chunk (bounds memory; fixed shapes)",
            _integer(1, 1 << 22), "chunk", field="chunk_size", stages={"sampling"}),
    )
}


def _field_type(key: Key):
    return tuple[int, ...] if isinstance(key.default, tuple) else type(key.default)


class _SettingsMethods:
    """Methods of :class:`Settings`."""

    __slots__ = ()

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> Settings:
        """Settings from canonical key values (``{"power": 8.0, "bandwidth": 200.0, ...}``,
        a point of a resolved plan): each converted once to its field's SI unit."""
        missing = [name for name in KEYS if name not in values]
        if missing:
            raise InputError(f"settings: no value for key {missing[0]!r}")
        return cls(**{k.field: k.si_value(values[k.name]) for k in KEYS.values()})

    def readings(self):
        """The setting's :class:`scjax.readings.Readings` (allocation reading, judger,
        timing, table clamp): what ``allocate``, ``deliver`` and ``APTable.predict``
        accept, so a geometry checked by hand is read as the sweep reads it."""
        return _readings(self)

    def view(self, *stages: str):
        """The fields of the keys declared for ``stages`` only, as a frozen, hashable
        dataclass (a stage handed it cannot read an undeclared key)."""
        cls = _view_class(tuple(sorted(stages)))
        return cls(**{f.name: getattr(self, f.name) for f in dataclasses.fields(cls)})


@dataclasses.dataclass(frozen=True)
class Settings(_SettingsMethods):
    """One sweep point in SI units: one field per key (``Key.field``), built by
    :meth:`from_values` from a point of a resolved plan. Written out so that type checkers
    and editors read it; :data:`KEYS` stays the one source of each field's key, unit and
    meaning (``help(scjax.sweep.KEYS[name])``), and a check at import names any key
    without its field here (or a field without its key)."""

    tx_power_mw: float
    bandwidth_hz: float
    n_geometries: int
    seed: int
    n_cavs: tuple[int, ...]
    n_subchannels: int
    threshold_3cav: float
    threshold_4cav: float
    distance_factor: float
    d_single_m: float
    d_max_m: float
    normalisation: str
    coverage: str
    coverage_samples: int
    ap_table: str
    ap_convention: str
    clamp_latency: bool
    frame_bits: float
    processing_latency_s: float
    latency_jitter_s: float
    age_charge: str
    frame_interval_s: float
    age: str
    late: str
    adjuster: str
    allocation: str
    noise_psd_dbm_hz: float
    noise_figure_db: float
    fading: str
    blockage: str
    shadowing_sigma_db: float
    antenna_gain_dbi: float
    antenna_height_m: float
    vehicle_height_m: float
    k_factor_sigma_db: float
    vehicles_per_lane: int
    collaborator_range_m: float
    joint_power: bool
    solver: str
    alpha_target: float
    min_bandwidth_quantile: float
    bootstrap_resamples: int
    ci_level: float
    bootstrap_blocks_above: int
    chunk_size: int


_declared = [f.name for f in dataclasses.fields(Settings)]
_wanted = [k.field for k in KEYS.values()]
if _declared != _wanted:
    _odd = next(f for f in (*_wanted, *_declared) if (f in _wanted) != (f in _declared)) \
        if set(_declared) != set(_wanted) else "order"
    raise ImportError(f"scjax.sweep.keys: Settings' fields must be the keys' fields in KEYS' "
                      f"order (first difference: {_odd})")
for _k in KEYS.values():
    if dataclasses.fields(Settings)[_wanted.index(_k.field)].type != (
            "tuple[int, ...]" if isinstance(_k.default, tuple) else type(_k.default).__name__):
        raise ImportError(f"scjax.sweep.keys: Settings.{_k.field} is not typed as key "
                          f"{_k.name}'s default")
assert len({k.field for k in KEYS.values()}) == len(KEYS), "two keys share a field"


@functools.lru_cache(maxsize=256)
def _readings(s):
    timing = delivery.Timing.from_names(age=s.age, late=s.late, adjuster=s.adjuster,
                                        age_charge=s.age_charge, frame_bits=s.frame_bits,
                                        frame_interval_s=s.frame_interval_s,
                                        processing_latency_s=s.processing_latency_s,
                                        latency_jitter_s=s.latency_jitter_s)
    return Readings(allocation=s.allocation,
                    judger=Judger(threshold_3cav=s.threshold_3cav,
                                  threshold_4cav=s.threshold_4cav,
                                  distance_factor=s.distance_factor, d_max_m=s.d_max_m),
                    timing=timing, clamp_latency=s.clamp_latency)


@functools.cache
def _view_class(stages: tuple[str, ...]):
    unknown = set(stages) - set(STAGES)
    if unknown:
        raise ValueError(f"unknown stage {sorted(unknown)[0]!r} (stages: {list(STAGES)})")
    fields = [(k.field, _field_type(k)) for k in KEYS.values() if k.stages & set(stages)]
    cls = dataclasses.make_dataclass(f"Settings[{'+'.join(stages)}]", fields, frozen=True)
    cls.__module__ = __name__
    return cls


def as_settings(point: Settings | Mapping[str, Any]) -> Settings:
    """``point`` as :class:`Settings` (a mapping of key values is converted once)."""
    return point if isinstance(point, Settings) else Settings.from_values(point)


def keys_of(stages) -> tuple[str, ...]:
    """Names of the keys some stage in ``stages`` reads, in registry order."""
    stages = set(stages)
    return tuple(name for name, k in KEYS.items() if k.stages & stages)


def defaults() -> dict[str, Any]:
    """Every key with its default."""
    return {name: key.default for name, key in KEYS.items()}


def check_point(values: dict[str, Any]) -> None:
    """Checks that involve several keys of one setting (one line, naming both)."""
    most = max(values["n_cavs"]) - 1
    if most > values["subchannels"]:
        raise InputError(
            f"n_cavs={format_value(values['n_cavs'])}: {most} collaborators need subchannels >= "
            f"{most} (each transmitting CAV occupies one sub-channel), got "
            f"subchannels={values['subchannels']}"
        )
    if values["joint_power"] and values["solver"] != "cvxpy":
        raise InputError(f"joint_power=true: needs solver=cvxpy, got solver={values['solver']}")
    if not values["d_single"] < values["d_max"]:
        raise InputError(
            f"d_single={format_value(values['d_single'])}: must be < d_max="
            f"{format_value(values['d_max'])} (m)"
        )


def help_table() -> str:
    """The key listing for ``--help``: key, default with unit, meaning, and the range of a
    numeric key (with where its bounds come from)."""
    rows = []
    width = max(len(k) for k in KEYS) + 2
    for key in KEYS.values():
        unit = f" {key.unit}" if key.unit else ""
        rows.append(f"  {key.name:<{width}}{key.describe_default() + unit:<16}{key.help}")
        if key.range is not None:
            why = f" ({key.range.why})" if key.range.why else ""
            rows.append(f"  {'':<{width}}{'':<16}range {key.range.text()}{unit}{why}")
    return "\n".join(rows)
