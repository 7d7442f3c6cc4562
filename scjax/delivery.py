"""Delivery: what a collaborator sends, how long it takes, how old it is at fusion, and
whether the ego fuses it. The one place in scjax that decides timing.

Per link (``[G, K]``, elementwise; any batch shape works) the inputs are the capacity
``C`` of its sub-channel (bit/s, from the allocation), the raw frame volume ``V`` (bit)
and the frame interval ``T`` (s). With ``q = C T / V`` (the share of a raw frame the link
can carry within one interval):

1. the **adjuster** sets the budget ``alpha`` (compressed / raw bits allowed);
2. the **codec** sends ``alpha_used(alpha) V <= alpha V`` bits (its rate ladder rarely
   fills the budget: the AP table's ``alpha_used`` column);
3. the **airtime charge** says which bits occupy the channel: ``sent`` (the codec's
   ``alpha_used V``, airtime ``t = alpha_used V / C``) or ``budget`` (the whole budget
   ``alpha V``, ``t = alpha V / C``); ``r = t / T = charged / q``;
4. a **processing latency** ``L`` (capture, encode, decode, feature backbone; plus, with a
   jitter ``J``, ``U(0, J)`` per link) is added to every collaborator's airtime: the frame
   is ready for fusion ``t + L`` after its capture;
5. the **age reading** turns ``t + L`` into the data age at fusion; the frame is *late*
   when ``t + L > T`` (it was not ready within its interval);
6. the **late reading** says whether a late frame is fused.

Readings (each one frozen description, looked up once by name: :data:`AGE_READINGS`,
:data:`LATE_READINGS`, :data:`ADJUSTERS`, :data:`AGE_CHARGES`):

* age ``frames`` (default): OpenCOOD's convention, under which the paper's perception
  results were produced. A frame ready within its interval is fused as synchronous (age
  0); one ready later is ``ceil((t + L) / T) - 1`` whole frames old. OpenCOOD counts a
  delay of ``d`` ms as ``d // 100`` frames at 10 Hz (DerrickXuNu/OpenCOOD,
  ``opencood/data_utils/datasets/basedataset.py``, ``time_delay_calculation``, whose frame
  index ``retrieve_base_data`` then reads); the two agree except at exact multiples of T,
  where a frame that arrives exactly at the end of its interval still counts as on time.
* age ``continuous``: the age is the delay ``t + L`` itself.
* late ``stale`` (default): a late frame is fused at its age. ``drop``: the ego fuses only
  the frames ready within the interval.
* adjuster ``fill`` (default; the paper's Eq. 2): ``alpha* = min(1, C T / V)``, the
  largest budget whose full use still arrives within T. ``rd`` (beyond the paper): per
  link, among ``alpha*`` and the positive alpha grid points of a single-link AP table
  (``alpha = 1`` included, even where it arrives late), the budget whose predicted AP is
  highest given the age its bits imply (the codec's rate-distortion-latency frontier;
  ``alpha*`` wins ties, so ``rd`` never predicts less than ``fill``).
  ``deadline`` (beyond the paper): ``alpha = min(1, C (T - L - J) / V)``, Eq. 2 with the
  interval shortened by the worst-case processing latency, so a compressed frame is ready
  within its interval whatever ``L`` (``L + J >= T`` leaves no budget: nothing is sent).
  At ``L = J = 0`` it is ``fill``, bit for bit.
* :data:`UNCOMPRESSED` (not a key: the budget of a scheme that does not compress, TWD):
  ``alpha = 1``, the raw frame.
* charge ``budget`` (default; the paper's reading of its adaptive encoder, Sec. III-B:
  "these trade-off parameters correspond one-to-one to compression ratios", so the encoder
  sends ``alpha* V`` bits and a compressed frame fills its interval exactly) or ``sent``
  (the bits the stand-in codec sends, fewer where its rate ladder does not fill the
  budget). Under ``budget`` ``fill``'s frame takes exactly ``T`` (``alpha* V / C == T``
  without a rounding ulp: ``q / q``), so at ``L = 0`` it is on time and the AP is that of
  ``sent``, bit for bit.

The knife edges. Without latency (``L = J = 0``) a frame is late when ``t / T > 1``, with
``t / T = charged / q`` (``fill``'s full budget: ``q / q = 1`` exactly). With latency a
frame is late when ``charged > q (1 - l)`` (``l = (L + u J) / T``, ``u ~ U(0, 1)``), the
very array ``deadline``'s budget is the minimum of, so its frames are never an ulp late.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from scjax import _validate as v
from scjax import compression, units
from scjax._jit import cached_jit
from scjax.errors import InputError

#: ``[G, K]`` per-link arrays (G geometries, K collaborator slots).
LinkFloats = Float[Array, "G K"]
LinkMask = Bool[Array, "G K"]

# --- the codec: bits sent at a budget -----------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Codec:
    """Fraction of the raw frame bits the codec sends at a budget, piecewise linear.

    Attributes:
        alpha: ``[A]`` budgets, increasing, from 0 to 1.
        used: ``[A]`` fraction of the raw bits sent at each budget, ``0 <= used <= alpha``.

    Build with :meth:`identity` (the codec fills the budget) or :meth:`from_callable`
    (e.g. ``APTable.alpha_used`` sampled on a grid); both check the invariants once.
    """

    alpha: jax.Array
    used: jax.Array

    @classmethod
    def identity(cls) -> Codec:
        """A codec that sends exactly its budget (``alpha_used(alpha) = alpha``)."""
        grid = np.array([0.0, 1.0])
        return cls.from_arrays(grid, grid)

    @classmethod
    def from_arrays(cls, alpha, used) -> Codec:
        a = np.asarray(alpha, float)
        u = np.asarray(used, float)
        if a.ndim != 1 or a.shape != u.shape or a.size < 2:
            raise InputError(f"codec alpha and used must be 1-d of one length >= 2, got shapes "
                             f"{a.shape} and {u.shape}")
        if not (np.isfinite(a).all() and np.isfinite(u).all()):
            raise InputError("codec alpha and used must be finite")
        if a[0] != 0.0 or a[-1] != 1.0 or np.any(np.diff(a) <= 0):
            raise InputError(f"codec alpha must increase strictly from 0 to 1, got {a.tolist()}")
        if np.any(u < 0) or np.any(u > a + 1e-12):
            k = int(np.argmax((u < 0) | (u > a + 1e-12)))
            raise InputError(f"codec used must lie in [0, alpha], got used={u[k]!r} at "
                             f"alpha={a[k]!r}")
        return cls(a, np.minimum(u, a))  # host arrays: the caller's precision decides

    @classmethod
    def from_callable(cls, alpha_used: Callable[[np.ndarray], np.ndarray], alpha_grid) -> Codec:
        """Sample ``alpha_used`` (host function, budgets -> sent fractions) on ``alpha_grid``
        (0 and 1 added); between the samples the codec is linear."""
        grid = np.union1d(np.clip(np.asarray(alpha_grid, float), 0.0, 1.0), [0.0, 1.0])
        return cls.from_arrays(grid, np.asarray(alpha_used(grid), float))

    def sent_fraction(self, alpha):
        """``alpha_used(alpha)``, never above ``alpha`` (same shape as ``alpha``)."""
        alpha = jnp.asarray(alpha)
        grid = jnp.asarray(self.alpha, alpha.dtype)
        used = jnp.interp(alpha, grid, jnp.asarray(self.used, alpha.dtype))
        return jnp.minimum(used, alpha)


# --- a single-link AP table (the value the rd adjuster maximises) -------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class LinkTable:
    """Predicted AP of the ego fusing one collaborator, on a (distance, alpha, age) grid.

    Attributes:
        distance_m: ``[D]`` increasing collaborator distances, m.
        alpha: ``[A]`` increasing budgets in [0, 1] (its positive points are ``rd``'s
            candidates).
        age_ms: ``[L]`` increasing data ages >= 0, ms.
        ap: ``[D, A, L]`` AP of the ego fusing that one collaborator.
        ap_alone: ``[]`` AP of the ego alone (the value of a frame that is not fused).

    Read multilinearly with every axis clamped to its grid (an age beyond the last point is
    as stale as the stalest measured). Build with :meth:`from_callable`, which samples a
    host predictor (e.g. an ``APTable``'s prediction for one fused collaborator).
    """

    distance_m: jax.Array
    alpha: jax.Array
    age_ms: jax.Array
    ap: jax.Array
    ap_alone: jax.Array

    @classmethod
    def from_callable(cls, predict: Callable, *, distance_m, alpha, age_ms, ap_alone) -> LinkTable:
        """``predict(distance_m, alpha, age_ms)`` (host, three equal-shape arrays -> AP of the
        same shape) sampled on the grid's cartesian product."""
        axes = {}
        for name, val in (("distance_m", distance_m), ("alpha", alpha), ("age_ms", age_ms)):
            a = np.asarray(val, float)
            if a.ndim != 1 or a.size < 1 or not np.isfinite(a).all() or np.any(np.diff(a) <= 0):
                raise InputError(f"link table {name} must be a finite, strictly increasing "
                                 f"1-d grid, got {val!r}")
            axes[name] = a
        if axes["alpha"][0] < 0 or axes["alpha"][-1] > 1 or not np.any(axes["alpha"] > 0):
            raise InputError(f"link table alpha must lie in [0, 1] with a positive point, "
                             f"got {axes['alpha'].tolist()}")
        if axes["age_ms"][0] < 0:
            raise InputError(f"link table age_ms must be >= 0, got {axes['age_ms'].tolist()}")
        d, a, t = np.meshgrid(axes["distance_m"], axes["alpha"], axes["age_ms"], indexing="ij")
        ap = np.asarray(predict(d, a, t), float)
        if ap.shape != d.shape or not np.isfinite(ap).all():
            raise InputError(f"link table predictor must return finite values of shape "
                             f"{d.shape}, got shape {ap.shape}")
        v.check_finite("ap_alone", ap_alone)
        return cls(*(axes[k] for k in ("distance_m", "alpha", "age_ms")), ap,
                   np.asarray(float(ap_alone)))

    def value(self, distance_m, alpha, age_ms):
        """AP of fusing one collaborator at ``(distance_m, alpha, age_ms)`` (equal shapes)."""
        dtype = jnp.result_type(alpha)
        (i0, w0), (i1, w1), (i2, w2) = (
            _bracket(jnp.asarray(g, dtype), x) for g, x in
            ((self.distance_m, distance_m), (self.alpha, alpha), (self.age_ms, age_ms)))
        ap = jnp.asarray(self.ap, dtype)
        out = 0.0
        for a, wa in ((i0, 1 - w0), (i0 + 1, w0)):
            for b, wb in ((i1, 1 - w1), (i1 + 1, w1)):
                for c, wc in ((i2, 1 - w2), (i2 + 1, w2)):
                    out = out + wa * wb * wc * ap[_clip_index(a, ap.shape[0]),
                                                  _clip_index(b, ap.shape[1]),
                                                  _clip_index(c, ap.shape[2])]
        return out


def _clip_index(i, n):
    return jnp.minimum(i, n - 1)


def _bracket(grid, x):
    """Lower index and weight of ``x`` on ``grid`` (clamped to its ends; 1 point: weight 0)."""
    n = grid.shape[0]
    if n == 1:
        return jnp.zeros(jnp.shape(x), jnp.int32), jnp.zeros(jnp.shape(x), grid.dtype)
    xc = jnp.clip(x, grid[0], grid[-1])
    i = jnp.clip(jnp.searchsorted(grid, xc, side="right") - 1, 0, n - 2)
    lo, hi = grid[i], grid[i + 1]
    return i, (xc - lo) / (hi - lo)


# --- the readings ------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class AgeReading:
    """How a delay becomes the data age at fusion.

    ``age_intervals(r, late)``: the age in frame intervals of a frame ready ``r`` intervals
    after its capture (``r = (t + L) / T``); ``late`` says it missed its interval (the
    kernel decides it, at the knife edge, see the module docstring).
    """

    name: str
    summary: str
    age_intervals: Callable


@dataclasses.dataclass(frozen=True)
class LateReading:
    """Whether a frame received after its interval (``t > T``) is fused."""

    name: str
    summary: str
    fuses_late: bool


@dataclasses.dataclass(frozen=True)
class Adjuster:
    """How a link's budget ``alpha`` is chosen.

    ``choose(q, link)``: budget ``[...]`` from the link's capacity in raw frames per
    interval ``q = C T / V`` (> 0 on the links that transmit); ``link`` is a
    :class:`_Link` (the timing, codec, link table and distances).
    """

    name: str
    summary: str
    choose: Callable
    needs_link_table: bool = False


def _frames(r, late):
    # late implies r > 1 (so ceil(r) - 1 >= 1) except at a knife edge's rounding: at least 1
    return jnp.where(late, jnp.maximum(jnp.ceil(r) - 1.0, 1.0), 0.0)


def _continuous(r, late):
    return r


@dataclasses.dataclass(frozen=True)
class AirtimeCharge:
    """Which bits occupy the channel: ``charged(alpha, sent)``, fractions of the raw frame."""

    name: str
    summary: str
    charged: Callable


def _charge_sent(alpha, sent):
    return sent


def _charge_budget(alpha, sent):
    return alpha


FRAMES = AgeReading("frames", "OpenCOOD's convention: a frame ready within its interval "
                    "(t + L <= T) is synchronous (age 0), a later one ceil((t + L)/T) - 1 whole "
                    "frames old", _frames)
CONTINUOUS = AgeReading("continuous", "the age is the delay t + L", _continuous)
SENT = AirtimeCharge("sent", "the airtime of the bits the codec sends, alpha_used V / C",
                     _charge_sent)
BUDGET = AirtimeCharge("budget", "the airtime of the whole Eq. 2 budget, alpha V / C (the "
                       "paper's encoder, whose compression ratio is alpha*)",
                       _charge_budget)
STALE = LateReading("stale", "a late frame (t > T) is fused at its age", True)
DROP = LateReading("drop", "only frames received within the interval (t <= T) are fused",
                   False)


@dataclasses.dataclass(frozen=True)
class _Latency:
    """A link's processing latency in frame intervals (scalars, or ``[G, K]`` with jitter).

    Attributes:
        intervals: ``l = (L + u J) / T``, ``u ~ U(0, 1)`` per link (``L / T`` without jitter).
        room: ``1 - l``, the share of the interval left for the airtime.
        worst_room: ``1 - (L + J) / T`` (<= ``room``; the same array when ``J = 0``).
    """

    intervals: jax.Array
    room: jax.Array
    worst_room: jax.Array

    @classmethod
    def of(cls, timing: Timing, key, shape, dtype) -> _Latency:
        T = jnp.asarray(timing.frame_interval_s, dtype)
        L = jnp.asarray(timing.processing_latency_s, dtype)
        J = jnp.asarray(timing.latency_jitter_s, dtype)
        worst = (L + J) / T
        worst_room = 1.0 - worst
        if timing.latency_jitter_s == 0.0:
            return cls(worst, worst_room, worst_room)
        intervals = (L + jax.random.uniform(key, shape, dtype) * J) / T  # <= worst: monotone
        return cls(intervals, 1.0 - intervals, worst_room)

    def expand(self) -> _Latency:
        """With a trailing axis of 1 (for an adjuster's candidates ``[..., C]``)."""
        grow = lambda a: a[..., None] if jnp.ndim(a) else a  # noqa: E731
        return _Latency(grow(self.intervals), grow(self.room), self.worst_room)


def _timeline(timing: Timing, alpha, sent, q, latency: _Latency):
    """``(charged, r, late, age)``: the fraction of the raw frame on the air, the airtime in
    intervals ``r = t / T``, whether the frame missed its interval (``t + L > T``) and its
    age at fusion in intervals (any matching shapes; see the module docstring's knife
    edges)."""
    charged = timing.charge.charged(alpha, sent)
    r = charged / q  # exactly 1 where fill's whole budget is charged
    if timing.adds_latency:
        late = charged > q * latency.room  # deadline's own bound: never late by an ulp
        ready = r + latency.intervals
    else:
        late = r > 1.0
        ready = r
    return charged, r, late, timing.age.age_intervals(ready, late)


@dataclasses.dataclass(frozen=True)
class _Link:
    """What an adjuster may read besides ``q``."""

    timing: Timing
    codec: Codec
    link_table: LinkTable | None
    distance_m: jax.Array
    capacity_bps: jax.Array
    latency: _Latency


def _fill(q, link):
    t = link.timing  # Eq. 2 (written once, in scjax.compression); equals min(q, 1) exactly
    return compression.alpha_star(link.capacity_bps, t.frame_bits, t.frame_interval_s)


def _uncompressed(q, link):
    return jnp.ones_like(q)


def _deadline(q, link):
    if not link.timing.adds_latency:
        return _fill(q, link)  # L = J = 0: Eq. 2 itself, bit for bit
    return jnp.clip(q * link.latency.worst_room, 0.0, 1.0)


def _rd(q, link):
    table, timing = link.link_table, link.timing
    grid = jnp.asarray(table.alpha, q.dtype)
    batch = q.shape
    cands = jnp.concatenate([_fill(q, link)[..., None],
                             jnp.broadcast_to(grid, batch + grid.shape)], axis=-1)  # [..., C]
    sent = link.codec.sent_fraction(cands)
    _, r, late, age = _timeline(timing, cands, sent, q[..., None], link.latency.expand())
    age_ms = 1e3 * timing.frame_interval_s * age
    fused = ~late | timing.late.fuses_late
    value = table.value(jnp.broadcast_to(link.distance_m[..., None], cands.shape), cands, age_ms)
    value = jnp.where(fused, value, jnp.asarray(table.ap_alone, q.dtype))
    positive = jnp.concatenate([jnp.ones(batch + (1,), bool),
                                jnp.broadcast_to(grid > 0, batch + grid.shape)], axis=-1)
    value = jnp.where(positive, value, -jnp.inf)  # a budget of 0 is not a delivery
    best = jnp.argmax(value, axis=-1)  # the first maximum: alpha* on ties
    return jnp.take_along_axis(cands, best[..., None], axis=-1)[..., 0]


FILL = Adjuster("fill", "Eq. 2, the paper's adjuster: alpha* = min(1, C T / V)", _fill)
DEADLINE = Adjuster("deadline", "beyond the paper: Eq. 2 with the interval shortened by the "
                    "processing latency, alpha = min(1, C (T - L - J) / V): a compressed frame "
                    "is ready within its interval whatever L", _deadline)
RD = Adjuster("rd", "beyond the paper: per link, the budget among alpha* and the AP table's "
              "alpha grid points (1 included) that maximises the single-link AP table's "
              "prediction at the age its bits imply", _rd, needs_link_table=True)
UNCOMPRESSED = Adjuster("uncompressed", "the raw frame, alpha = 1 (a scheme that does not "
                        "compress, TWD)", _uncompressed)

AGE_READINGS: Mapping[str, AgeReading] = {r.name: r for r in (FRAMES, CONTINUOUS)}
LATE_READINGS: Mapping[str, LateReading] = {r.name: r for r in (STALE, DROP)}
ADJUSTERS: Mapping[str, Adjuster] = {a.name: a for a in (FILL, DEADLINE, RD)}
AGE_CHARGES: Mapping[str, AirtimeCharge] = {c.name: c for c in (SENT, BUDGET)}

#: The largest processing latency and jitter a Timing accepts, s (ten 100 ms frames).
MAX_LATENCY_S = 1.0


def lookup(kind: str, table: Mapping, name: str):
    """``table[name]``, or an :class:`InputError` naming ``kind``, the value and the choices."""
    try:
        return table[name]
    except (KeyError, TypeError):
        raise InputError(f"{kind} must be one of {tuple(table)}, got {name!r}") from None


@dataclasses.dataclass(frozen=True)
class Timing:
    """The static part of a delivery: the readings, V, T and the processing latency (checked
    once here).

    Attributes:
        age, late, adjuster, charge: the readings (module docstring).
        frame_bits: V, bit. frame_interval_s: T, s.
        processing_latency_s: L, s, in [0, :data:`MAX_LATENCY_S`]: capture, encode, decode
            and feature backbone, added to every collaborator's airtime.
        latency_jitter_s: J, s, in [0, :data:`MAX_LATENCY_S`]: each link's latency is
            ``L + U(0, J)``, drawn from the key handed to :func:`deliver` (OpenCOOD's
            'real' asynchronous mode draws ``U(0, overhead)``).

    Hashable, so :func:`deliver` compiles once per Timing; the codec and the single-link
    table are array arguments of :func:`deliver` instead.
    """

    age: AgeReading = FRAMES
    late: LateReading = STALE
    adjuster: Adjuster = FILL
    frame_bits: float = units.FRAME_BITS
    frame_interval_s: float = units.FRAME_INTERVAL_S
    charge: AirtimeCharge = BUDGET
    processing_latency_s: float = 0.0
    latency_jitter_s: float = 0.0

    def __post_init__(self):
        v.check_positive("frame_bits", self.frame_bits)
        v.check_positive("frame_interval_s", self.frame_interval_s)
        for name in ("processing_latency_s", "latency_jitter_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.floating, np.integer))
                    and 0.0 <= float(value) <= MAX_LATENCY_S):
                raise InputError(f"{name} must be a number in [0, {MAX_LATENCY_S:g}] s, "
                                 f"got {value!r}")
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, "frame_bits", float(self.frame_bits))
        object.__setattr__(self, "frame_interval_s", float(self.frame_interval_s))

    @property
    def adds_latency(self) -> bool:
        """Whether any latency is added to the airtime (``L > 0`` or ``J > 0``)."""
        return self.processing_latency_s > 0.0 or self.latency_jitter_s > 0.0

    @classmethod
    def from_names(cls, *, age: str = FRAMES.name, late: str = STALE.name,
                   adjuster: str = FILL.name, age_charge: str = BUDGET.name,
                   **kwargs) -> Timing:
        """The readings by their key names (``InputError`` naming the key otherwise)."""
        return cls(age=lookup("age", AGE_READINGS, age), late=lookup("late", LATE_READINGS, late),
                   adjuster=lookup("adjuster", ADJUSTERS, adjuster),
                   charge=lookup("age_charge", AGE_CHARGES, age_charge), **kwargs)

    def uncompressed(self) -> Timing:
        """The same readings for a scheme that sends raw frames (TWD)."""
        return dataclasses.replace(self, adjuster=UNCOMPRESSED)


# --- the kernel --------------------------------------------------------------------------


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Delivery:
    """Per-link delivery (all ``[G, K]``; 0 / False on links that do not transmit).

    Attributes:
        alpha: budget set by the adjuster (compressed / raw bits allowed), in [0, 1].
        bits_sent: bits on the air under the airtime charge: the codec's
            ``alpha_used(alpha) V <= alpha V`` (``sent``) or the budget ``alpha V``
            (``budget``).
        transmit_time_s: the airtime ``t = bits_sent / C``, s (the processing latency not
            included).
        age_s: data age at fusion under the age reading (of ``t + L``), s.
        late: the frame was not ready within its interval (``t + L > T``).
        fused: the ego fuses the frame (the link transmits, its budget fits one of the
            codec's rungs, and it is on time or the late reading fuses late frames).
    """

    alpha: jax.Array
    bits_sent: jax.Array
    transmit_time_s: jax.Array
    age_s: jax.Array
    late: jax.Array
    fused: jax.Array


def deliver(
    capacity_bps: LinkFloats,
    transmits: LinkMask,
    *,
    compresses: bool,
    timing: Timing | None = None,
    readings=None,
    codec: Codec | None = None,
    distance_m: LinkFloats | None = None,
    link_table: LinkTable | None = None,
    key: jax.Array | None = None,
) -> Delivery:
    """Budget, bits sent, transmit time, age at fusion and fused flag of every link.

    Args:
        capacity_bps: ``[G, K]`` capacity C of each link's sub-channel, bit/s (>= 0).
        transmits: ``[G, K]`` bool, the links the scheme lets transmit (the judger's and
            the allocation's choice); a link with ``C = 0`` never delivers.
        compresses: the scheme compresses (``Scheme.compresses``); False: the raw frame is
            sent (:data:`UNCOMPRESSED`, TWD) whatever ``timing``'s adjuster. Required: a
            delivery cannot guess the scheme.
        timing: the readings, V and T (default ``Timing()``: the sweep's defaults).
        readings: a :class:`scjax.readings.Readings` instead (its ``timing``).
        codec: the codec's ``alpha_used`` curve (default :meth:`Codec.identity`).
        distance_m: ``[G, K]`` collaborator distance, m (read by the ``rd`` adjuster only).
        link_table: the single-link AP table (the ``rd`` adjuster only).
        key: PRNG key of the latency jitter ``U(0, J)`` (needed when ``J > 0`` only); the
            sweep passes its chunk's key, so every scheme sees the same draws.

    Any batch shape works in place of ``[G, K]`` (the kernel is elementwise per link).

    Returns:
        :class:`Delivery`, in the float dtype of ``capacity_bps``. Values are not checked
        here (the allocation produces them); the readings are checked where ``timing`` is
        built, the codec and the link table where they are built.
    """
    if timing is not None and readings is not None:
        raise InputError("timing and readings: give one (readings.timing is the timing)")
    if not isinstance(compresses, bool):
        raise InputError(f"compresses must be a bool (Scheme.compresses), got {compresses!r}")
    timing = readings.timing if readings is not None else Timing() if timing is None else timing
    if not compresses:
        timing = timing.uncompressed()
    return _deliver(capacity_bps, transmits, timing=timing, codec=codec, distance_m=distance_m,
                    link_table=link_table, key=key)


@cached_jit(static_argnames=("timing",))
def _deliver(capacity_bps, transmits, *, timing: Timing, codec, distance_m, link_table,
             key=None) -> Delivery:
    """:func:`deliver`'s kernel (static: one compilation per Timing and shape)."""
    c = jnp.asarray(capacity_bps)
    dtype = c.dtype if jnp.issubdtype(c.dtype, jnp.floating) else jnp.float32
    c = c.astype(dtype)
    if timing.adjuster.needs_link_table and (link_table is None or distance_m is None):
        raise InputError(f"adjuster={timing.adjuster.name!r} needs link_table and distance_m "
                         "(the AP table's single-link prediction at each link's distance)")
    if timing.latency_jitter_s > 0 and key is None:
        raise InputError(f"latency_jitter={1e3 * timing.latency_jitter_s:g} (ms) needs a PRNG "
                         "key (deliver(..., key=...))")
    codec = Codec.identity() if codec is None else codec
    dist = jnp.zeros_like(c) if distance_m is None else jnp.asarray(distance_m, dtype)
    on = jnp.asarray(transmits, bool) & (c > 0)
    T = timing.frame_interval_s
    # raw frames the link carries per interval, in Eq. 2's order of operations
    q = jnp.where(on, c * T / timing.frame_bits, 1.0)
    latency = _Latency.of(timing, key, c.shape, dtype)
    alpha = timing.adjuster.choose(q, _Link(timing, codec, link_table, dist, c, latency))
    sent = codec.sent_fraction(alpha)
    charged, r, late, age = _timeline(timing, alpha, sent, q, latency)
    late = on & late
    # a budget below the codec's lowest rung sends nothing: the ego has nothing to fuse
    fused = on & (sent > 0) & (~late | timing.late.fuses_late)
    zero = jnp.zeros_like(c)
    return Delivery(
        alpha=jnp.where(on, alpha, zero),
        bits_sent=jnp.where(on, charged * timing.frame_bits, zero),
        transmit_time_s=jnp.where(on, r * T, zero),
        age_s=jnp.where(fused, age * T, zero),
        late=late,
        fused=fused,
    )


__all__ = [
    "ADJUSTERS",
    "AGE_CHARGES",
    "AGE_READINGS",
    "BUDGET",
    "DEADLINE",
    "MAX_LATENCY_S",
    "SENT",
    "CONTINUOUS",
    "DROP",
    "FILL",
    "FRAMES",
    "LATE_READINGS",
    "RD",
    "STALE",
    "UNCOMPRESSED",
    "Adjuster",
    "AgeReading",
    "AirtimeCharge",
    "Codec",
    "Delivery",
    "LateReading",
    "LinkTable",
    "Timing",
    "deliver",
    "lookup",
]
