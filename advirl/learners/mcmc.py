"""Convergence diagnostics of Markov chains: split-R̂ and the effective sample size.

Both follow Gelman et al., *Bayesian Data Analysis* (3rd ed., §11.4–11.5), per coordinate,
for ``samples`` of shape ``(M, N, d)``: ``M`` chains of ``N`` draws of ``d`` coordinates.
"""

from __future__ import annotations

import numpy as np

#: When chains count as mixed: split-R̂ at most this, and at least :data:`ESS_MIN` effective
#: draws, in every coordinate.
RHAT_MAX = 1.05
ESS_MIN = 200.0


def _between_within(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(var⁺, W)``: the pooled variance estimate and the mean within-chain variance."""
    n = samples.shape[1]
    within = samples.var(axis=1, ddof=1).mean(axis=0)
    between = n * samples.mean(axis=1).var(axis=0, ddof=1)
    return (n - 1) / n * within + between / n, within


def split_rhat(samples: np.ndarray) -> np.ndarray:
    """Split-R̂ per coordinate: each chain cut in halves, ``sqrt(var⁺ / W)`` over the ``2M``
    half-chains. Near 1 when the chains agree; above :data:`RHAT_MAX` they have not mixed."""
    half = samples.shape[1] // 2
    halves = np.concatenate([samples[:, :half], samples[:, half : 2 * half]])
    pooled, within = _between_within(halves)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(within > 0, np.sqrt(pooled / within), np.where(pooled > 0, np.inf, 1.0))


def effective_sample_size(samples: np.ndarray) -> np.ndarray:
    """ESS per coordinate, ``MN / τ`` with ``τ = 1 + 2 Σ_t ρ̂_t``: the autocorrelations
    ``ρ̂_t = 1 − (W − mean_m γ̂_{m,t}) / var⁺`` combined across chains, summed in pairs up to
    the first negative pair and made monotone (Geyer's initial monotone sequence)."""
    m, n, _ = samples.shape
    centred = samples - samples.mean(axis=1, keepdims=True)
    size = 1 << (2 * n - 1).bit_length()
    spectrum = np.fft.rfft(centred, n=size, axis=1)
    autocov = np.fft.irfft(spectrum * np.conj(spectrum), n=size, axis=1)[:, :n] / n  # biased γ̂_{m,t}
    pooled, _ = _between_within(samples)
    within = autocov[:, 0].mean(axis=0) * n / (n - 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = 1.0 - (within - autocov.mean(axis=0)) / pooled  # (n, d)
    rho[0] = 1.0
    pairs = rho[: 2 * (n // 2)].reshape(n // 2, 2, -1).sum(axis=1)
    positive = np.cumprod(pairs > 0, axis=0).astype(bool)  # up to the first negative pair
    monotone = np.minimum.accumulate(np.where(positive, pairs, np.inf), axis=0)
    tau = -1.0 + 2.0 * np.where(positive, monotone, 0.0).sum(axis=0)
    return np.where(pooled > 0, m * n / np.maximum(tau, 1.0 / np.log10(m * n)), float(m * n))


def mixed(samples: np.ndarray) -> bool:
    """Whether every coordinate's split-R̂ is at most :data:`RHAT_MAX` and its effective
    sample size at least :data:`ESS_MIN`."""
    return bool(split_rhat(samples).max() <= RHAT_MAX and effective_sample_size(samples).min() >= ESS_MIN)
