"""Frame volume and the channel-aware compression ratio (Eq. 2).

Eq. 2 writes ``alpha* = SC / V``: a rate over a volume. It is read here with the frame
interval T as the latency budget: a CAV must deliver one frame per interval, so it can send
``SC * T`` bits of a ``V``-bit frame, ``alpha* = min(1, SC * T / V)`` (the paper's
``0 <= alpha* <= 1``). What the codec then sends, how long it takes and how old the frame
is at fusion is :mod:`scjax.delivery`'s (the one place that decides timing).

Eq. 2 is written once, in :func:`alpha_star` (a pure kernel, traceable, no checks): the
allocation stage calls it inside its compiled program, and :func:`compression_ratio` is
the checked entry point for callers outside ``jit``.
"""

from __future__ import annotations

import jax.numpy as jnp

from scjax import _validate as v
from scjax import units

__all__ = ["alpha_star", "compression_ratio", "frame_bits"]


def frame_bits(
    *, n_cameras: int = 4, width_px: int = 800, height_px: int = 600, bits_per_pixel: int = 24
) -> float:
    """Raw volume of one CAV's camera frame, bits (default: the OPV2V rig, 46.08 Mbit)."""
    for name, value in (
        ("n_cameras", n_cameras),
        ("width_px", width_px),
        ("height_px", height_px),
        ("bits_per_pixel", bits_per_pixel),
    ):
        v.check_int_range(name, value, 1, 1 << 20)
    return float(n_cameras * width_px * height_px * bits_per_pixel)


def compression_ratio(
    capacity_bps, *, frame_bits=units.FRAME_BITS, frame_interval_s=units.FRAME_INTERVAL_S
):
    """Eq. 2: ``alpha* = min(1, SC T / V)`` in [0, 1], same shape as ``capacity_bps``.

    ``capacity_bps`` >= 0 (bit/s); ``frame_bits`` V > 0; ``frame_interval_s`` T > 0.
    """
    v.check_nonnegative("capacity_bps", capacity_bps)
    v.check_positive("frame_bits", frame_bits)
    v.check_positive("frame_interval_s", frame_interval_s)
    return alpha_star(jnp.asarray(capacity_bps), frame_bits, frame_interval_s)


def alpha_star(capacity_bps, frame_bits, frame_interval_s):
    """Eq. 2 kernel, ``min(1, C T / V)`` clipped to [0, 1], elementwise; no input checks
    (traceable: arguments may be tracers; the caller checks them at its boundary)."""
    return jnp.clip(capacity_bps * frame_interval_s / frame_bits, 0.0, 1.0)
