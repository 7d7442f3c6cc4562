"""Variable-rate learned codec for the collaborators' BEV rasters: a modulated autoencoder.

One network serves every rate (Yang et al. 2020, "Variable rate deep image compression with
modulated autoencoder"): a small MLP maps the trade-off ``lambda`` to a positive
per-channel modulation vector m(lambda) that scales the encoder's latents before rounding
(and a demodulation 1 / m after), plus the per-channel scales of a factorised logistic
entropy model. Training minimises ``R / R_raw + lambda * MSE`` with lambda drawn
log-uniformly, additive uniform noise standing in for rounding (Balle et al. 2017).

The rate of a frame is measured, not assumed: the ideal code length of the rounded latents
under the entropy model, ``sum -log2 P(y_hat)`` bits (what an arithmetic coder with that
model attains to within a few bytes), and ``alpha = bits / raw_bits`` with
``raw_bits = 8 * 2 * H * W`` (the raster sent as 8-bit values). Rate control sends, per
frame, the highest-quality rung of a lambda ladder whose bits fit the budget
``alpha * raw_bits``; when not even the lowest rung fits, nothing arrives in time and the
collaborator contributes nothing to that frame; ``alpha >= 1`` sends the raw raster.
The encoder runs once per frame (modulation is applied after it), so trying every rung
costs only the rounding and the code length; only the chosen rung is decoded.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from scjax.perception import nn

LATENT_CHANNELS = 8
#: Distortion weights of the (evidence, visibility) channels in training, mean 1. The
#: vehicles are a few per cent of the evidence pixels; with plain MSE the codec learns to
#: send the large visibility areas and drop every vehicle, so the evidence channel, which
#: carries the detections, is weighted 10 : 1.
CHANNEL_WEIGHTS = jnp.array([20.0 / 11.0, 2.0 / 11.0])
RAW_BITS_PER_VALUE = 8
#: log10 range of the trade-off lambda the codec is trained over.
LOG10_LAMBDA_RANGE = (-1.0, 3.5)


@dataclasses.dataclass(frozen=True)
class CodecConfig:
    hidden: int = 16
    latent: int = LATENT_CHANNELS
    n_ladder: int = 10  # rungs of the rate-control ladder (log-spaced lambdas)


def init(key, cfg: CodecConfig = CodecConfig()) -> dict:
    ks = jax.random.split(key, 8)
    p = {}
    p["e1_w"], p["e1_b"] = nn.conv_init(ks[0], 2, cfg.hidden)
    p["e2_w"], p["e2_b"] = nn.conv_init(ks[1], cfg.hidden, cfg.latent)
    p["d1_w"], p["d1_b"] = nn.conv_init(ks[2], cfg.latent, cfg.hidden)
    p["d2_w"], p["d2_b"] = nn.conv_init(ks[3], cfg.hidden, cfg.hidden)
    p["d3_w"], p["d3_b"] = nn.conv_init(ks[4], cfg.hidden, 2)
    p["m1_w"], p["m1_b"] = nn.dense_init(ks[5], 1, 32)
    p["m2_w"], p["m2_b"] = nn.dense_init(ks[6], 32, 2 * cfg.latent)
    p["m2_w"] = np.float32(0.1) * p["m2_w"]
    p["m2_b"][: cfg.latent] = 2.0  # start with latents well above 1 step
    return nn.to_device(p)  # built on the host: no program


def modulation(p, log10_lam):
    """(m, scale) each [..., C] > 0 from log10 lambda [...]: the channel modulation and the
    entropy model's per-channel logistic scale."""
    hid = jax.nn.relu(jnp.asarray(log10_lam)[..., None] * p["m1_w"][0] + p["m1_b"])
    out = hid @ p["m2_w"] + p["m2_b"]
    c = out.shape[-1] // 2
    return jax.nn.softplus(out[..., :c]) + 1e-3, jax.nn.softplus(out[..., c:]) + 0.05


def encode(p, x):
    """Unmodulated latents [N, H/2, W/2, C] of rasters x [N, H, W, 2]."""
    h = jax.nn.relu(nn.conv(x, p["e1_w"], p["e1_b"], stride=2))
    return nn.conv(h, p["e2_w"], p["e2_b"])


def decode(p, y_hat, log10_lam):
    """Reconstruction [N, H, W, 2] from modulated, rounded latents and log10 lambda [N].

    The output layer is linear (clipped to [0, 1] where a raster is delivered): a sigmoid
    output saturates on the mostly empty evidence channel and then never learns the few
    vehicle pixels."""
    m, _ = modulation(p, log10_lam)
    h = y_hat / m[:, None, None, :]
    h = jax.nn.relu(nn.conv(h, p["d1_w"], p["d1_b"]))
    h = jax.nn.relu(nn.conv(nn.upsample2(h), p["d2_w"], p["d2_b"]))
    return nn.conv(h, p["d3_w"], p["d3_b"])


def _decode_clipped(p, y_hat, log10_lam):
    return jnp.clip(decode(p, y_hat, log10_lam), 0.0, 1.0)


def code_length_bits(p, y_hat, log10_lam):
    """Code length of y_hat [N, h, w, C] under the factorised logistic model, bits [N]."""
    _, scale = modulation(p, log10_lam)
    s = scale[:, None, None, :]
    prob = jax.nn.sigmoid((y_hat + 0.5) / s) - jax.nn.sigmoid((y_hat - 0.5) / s)
    return -jnp.sum(jnp.log2(jnp.maximum(prob, 1e-9)), axis=(1, 2, 3))


def raw_bits(hw: tuple[int, int]) -> float:
    """Bits of one uncompressed raster: 2 channels of H x W values at 8 bits."""
    return float(RAW_BITS_PER_VALUE * 2 * hw[0] * hw[1])


@jax.jit
def compress(p, x, log10_lam):
    """Round trip at one lambda per frame: (reconstruction [N, H, W, 2], bits [N])."""
    m, _ = modulation(p, log10_lam)
    y_hat = jnp.round(encode(p, x) * m[:, None, None, :])
    return _decode_clipped(p, y_hat, log10_lam), code_length_bits(p, y_hat, log10_lam)


def ladder(cfg: CodecConfig = CodecConfig()) -> np.ndarray:
    """log10 lambda of the rate-control rungs, lowest rate first."""
    return np.linspace(*LOG10_LAMBDA_RANGE, cfg.n_ladder)


@jax.jit
def _rung_bits(p, x, rungs):
    y = encode(p, x)

    def one(l10):
        lam = jnp.full(x.shape[0], l10)
        m, _ = modulation(p, lam)
        return code_length_bits(p, jnp.round(y * m[:, None, None, :]), lam)

    return y, jax.lax.map(one, rungs)  # [N, h, w, C], [R, N]


@jax.jit
def _deliver(p, x, y, bits, rungs, alpha, raw):
    """Per budget alpha [A]: received [A, N, H, W, 2], delivered [A, N], bits used [A, N]."""
    fits = bits[None, :, :] <= (alpha[:, None, None] * raw)  # [A, R, N]
    best = jnp.max(jnp.where(fits, jnp.arange(bits.shape[0])[None, :, None], -1), axis=1)
    delivered = best >= 0
    l10 = rungs[jnp.maximum(best, 0)]  # [A, N]
    used = jnp.take_along_axis(bits, jnp.maximum(best, 0), axis=0)  # [A, N]

    def dec(l):
        m, _ = modulation(p, l)
        return _decode_clipped(p, jnp.round(y * m[:, None, None, :]), l)

    rec = jax.lax.map(dec, l10)
    raw_mode = alpha[:, None] >= 1.0
    rec = jnp.where(raw_mode[..., None, None, None], x[None],
                    rec * delivered[..., None, None, None])
    used = jnp.where(raw_mode, raw, jnp.where(delivered, used, 0.0))
    return rec, delivered | raw_mode, used


@jax.jit
def _deliver_per_frame(p, x, y, bits, rungs, alpha, raw):
    fits = bits <= alpha[None, :] * raw  # [R, N]
    best = jnp.max(jnp.where(fits, jnp.arange(bits.shape[0])[:, None], -1), axis=0)
    delivered = best >= 0
    l10 = rungs[jnp.maximum(best, 0)]
    used = jnp.take_along_axis(bits, jnp.maximum(best, 0)[None], axis=0)[0]
    m, _ = modulation(p, l10)
    rec = _decode_clipped(p, jnp.round(y * m[:, None, None, :]), l10) * delivered[:, None, None, None]
    raw_mode = alpha >= 1.0
    rec = jnp.where(raw_mode[:, None, None, None], x, rec)
    used = jnp.where(raw_mode, raw, jnp.where(delivered, used, 0.0))
    return rec, delivered | raw_mode, used


def rate_controlled_per_frame(p, x, alpha, *, cfg: CodecConfig = CodecConfig()):
    """As :func:`rate_controlled` with one budget per frame: alpha ``[N]``.

    Returns (received ``[N, H, W, 2]``, delivered ``[N]``, alpha_used ``[N]``).
    """
    alpha = jnp.asarray(alpha, jnp.float32)
    raw = raw_bits(x.shape[1:3])
    rungs = jnp.asarray(ladder(cfg), jnp.float32)
    y, bits = _rung_bits(p, x, rungs)
    rec, delivered, used = _deliver_per_frame(p, x, y, bits, rungs, alpha, raw)
    return rec, delivered, used / raw


def rate_controlled(p, x, alpha, *, cfg: CodecConfig = CodecConfig()):
    """What arrives at the ego when a frame may use ``alpha`` of the raw bits.

    Args:
        p: codec parameters; x: ``[N, H, W, 2]`` rasters; alpha: ``[A]`` budgets in [0, 1]
            (every frame is coded at every budget).

    Returns:
        (received ``[A, N, H, W, 2]`` (zero rasters where not delivered), delivered
        ``[A, N]`` bool, alpha_used ``[A, N]`` = bits sent / raw bits). Only the budgets
        that send a coded frame are decoded: ``alpha >= 1`` sends the raw raster, and a
        budget that no frame's lowest rung fits sends nothing.
    """
    alpha_np = np.atleast_1d(np.asarray(alpha, float))
    raw = raw_bits(x.shape[1:3])
    rungs = jnp.asarray(ladder(cfg), jnp.float32)
    y, bits = _rung_bits(p, x, rungs)
    fits_any = np.asarray(jnp.min(bits, axis=0) <= jnp.asarray(alpha_np, jnp.float32)[:, None]
                          * raw).any(axis=1)
    coded = (alpha_np < 1.0) & fits_any
    recs, dels, useds = [], [], []
    if coded.any():
        r, d, u = _deliver(p, x, y, bits, rungs, jnp.asarray(alpha_np[coded], jnp.float32), raw)
    j = 0
    for a, c in zip(alpha_np, coded, strict=True):
        if c:
            recs.append(r[j]), dels.append(d[j]), useds.append(u[j])
            j += 1
        elif a >= 1.0:
            recs.append(x), dels.append(jnp.ones(x.shape[0], bool))
            useds.append(jnp.full(x.shape[0], raw, jnp.float32))
        else:
            recs.append(jnp.zeros_like(x)), dels.append(jnp.zeros(x.shape[0], bool))
            useds.append(jnp.zeros(x.shape[0], jnp.float32))
    return jnp.stack(recs), jnp.stack(dels), jnp.stack(useds) / raw


def train(key, rasters_fn, *, steps: int, batch: int, lr: float = 5e-3,
          cfg: CodecConfig = CodecConfig(), log=print):
    """Train the modulated autoencoder: loss ``bits / raw_bits + lambda * MSE``.

    ``rasters_fn(key, batch) -> [batch, H, W, 2]`` supplies clean collaborator rasters.
    Returns (params, history of (step, loss)).
    """
    k_init, key = jax.random.split(key)
    p = init(k_init, cfg)
    opt = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.1))
    state = opt.init(p)

    def loss_fn(p, x, l10, noise_key):
        m, _ = modulation(p, l10)
        y = encode(p, x) * m[:, None, None, :]
        # Rate through additive uniform noise, reconstruction through straight-through
        # rounding (the "mixed" quantisation proxy of Minnen & Singh 2020).
        y_t = y + jax.random.uniform(noise_key, y.shape, minval=-0.5, maxval=0.5)
        y_r = y + jax.lax.stop_gradient(jnp.round(y) - y)
        x_hat = decode(p, y_r, l10)
        rate = code_length_bits(p, y_t, l10) / raw_bits(x.shape[1:3])
        mse = jnp.mean(CHANNEL_WEIGHTS * (x_hat - x) ** 2, axis=(1, 2, 3))
        # Each lambda's objective is divided by sqrt(1 + lambda) so that the high-rate end
        # does not dominate the shared weights' gradient (the per-lambda optimum is unchanged).
        return jnp.mean((rate + (10.0**l10) * mse) / jnp.sqrt(1.0 + 10.0**l10))

    @jax.jit
    def step(p, state, x, key):
        k1, k2 = jax.random.split(key)
        l10 = jax.random.uniform(k1, (x.shape[0],), minval=LOG10_LAMBDA_RANGE[0],
                                 maxval=LOG10_LAMBDA_RANGE[1])
        loss, g = jax.value_and_grad(loss_fn)(p, x, l10, k2)
        upd, state = opt.update(g, state, p)
        return optax.apply_updates(p, upd), state, loss

    hist = []
    for i in range(steps):
        key, kd, ks = jax.random.split(key, 3)
        p, state, loss = step(p, state, rasters_fn(kd, batch), ks)
        if i % max(1, steps // 10) == 0 or i == steps - 1:
            hist.append((i, float(loss)))
            log(f"codec step {i}: loss {float(loss):.5f}")
    return p, hist


def rate_distortion(p, x, *, cfg: CodecConfig = CodecConfig()):
    """R-D curve on rasters x [N, H, W, 2]: per rung, log10 lambda, mean and s.d. of alpha,
    MSE (both channels, and each), PSNR (dB, peak 1, both channels)."""
    out = []
    for l10 in ladder(cfg):
        rec, bits = compress(p, x, jnp.full(x.shape[0], l10, jnp.float32))
        alpha = np.asarray(bits) / raw_bits(x.shape[1:3])
        mse = float(jnp.mean((rec - x) ** 2))
        out.append(dict(log10_lambda=float(l10), alpha=float(alpha.mean()),
                        alpha_sd=float(alpha.std()), mse=mse,
                        mse_evidence=float(jnp.mean((rec[..., 0] - x[..., 0]) ** 2)),
                        mse_visibility=float(jnp.mean((rec[..., 1] - x[..., 1]) ** 2)),
                        psnr_db=float(10 * np.log10(1.0 / max(mse, 1e-12)))))
    return out
