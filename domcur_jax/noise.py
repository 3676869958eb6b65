"""Temporally correlated ("coloured") Gaussian exploration noise along an episode.

PPO's Gaussian policy draws u_t = mu(x_t) + sigma * n_t. Plain PPO takes n_t white
(independent per step). With ``PPOConfig.noise_exponent`` = beta > 0 (``domcur_jax.train``
uses it after the model-only warm-up; the warm-up stays white) the sequence
n_1..n_T of each episode and action dimension is instead a stationary Gaussian process
with power spectrum ~ 1/f^beta (beta = 1: pink noise; larger beta: slower drifts), so
exploration keeps a direction for many steps instead of averaging out. Every n_t is still
exactly N(0, 1) on its own, so the per-step log-probabilities PPO uses are those of the
policy's per-step marginal, as with white noise (the scheme of Hollenstein et al., "Colored
noise in PPO", AAAI 2024; written here from the spectrum, not from their code).

How: draw complex Gaussian Fourier coefficients X_k = s_k (a_k + i b_k) for the T-point
real FFT, scale s_k = f_k^(-beta/2) (f_0 takes f_1's scale, so no infinite mean term),
transform back, and divide by the exact marginal standard deviation, which Parseval gives
in closed form: the sequence is circularly stationary, so every step has the same
variance (``marginal_std``). beta = 0 makes every s_k = 1 (with the real-only k = 0 and
Nyquist terms scaled by sqrt 2), i.e. exactly white noise.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def spectrum_scales(length: int, exponent: float) -> np.ndarray:
    """s_k for the length-``length`` real FFT (``length // 2 + 1`` frequencies), with
    the real-only terms (k = 0 and, for even length, Nyquist) scaled by sqrt 2 so that
    every frequency carries the power its f^(-exponent) asks for."""
    if length < 1:
        raise ValueError(f"noise length must be >= 1, got {length}")
    if not exponent >= 0:  # also rejects NaN
        raise ValueError(f"noise exponent must be >= 0, got {exponent}")
    freqs = np.fft.rfftfreq(length)
    freqs[0] = freqs[1] if length > 1 else 1.0
    scales = freqs ** (-exponent / 2.0)
    scales[0] *= np.sqrt(2.0)
    if length % 2 == 0 and length > 1:
        scales[-1] *= np.sqrt(2.0)
    return scales


def marginal_std(length: int, exponent: float) -> float:
    """Standard deviation of every step of irfft(X) (before normalisation).

    x_t = (1/T)[Re X_0 + 2 sum_{0<k<T/2} Re(X_k e^{2 pi i k t/T}) + Re X_{T/2} (-1)^t];
    each Re(X_k e^{i theta}) has variance s_k^2 for any theta, and the real-only terms
    keep only Re, so var x_t = (s_0^2 + 4 sum_{0<k<T/2} s_k^2 + s_{T/2}^2) / T^2.
    """
    s2 = spectrum_scales(length, exponent) ** 2
    weights = np.full_like(s2, 4.0)
    weights[0] = 1.0
    if length % 2 == 0 and length > 1:
        weights[-1] = 1.0
    return float(np.sqrt(np.sum(weights * s2)) / length)


def coloured_normal(key: jax.Array, exponent: float, length: int, shape: tuple[int, ...]) -> jax.Array:
    """(length, *shape) noise: along axis 0 a 1/f^exponent Gaussian process, independent
    across ``shape``; every element exactly N(0, 1). exponent = 0 is white noise (drawn
    directly, bit-for-bit ``jax.random.normal``)."""
    if exponent == 0:
        return jax.random.normal(key, (length, *shape))
    scales = jnp.asarray(spectrum_scales(length, exponent)).reshape((-1,) + (1,) * len(shape))
    k_re, k_im = jax.random.split(key)
    n_freq = scales.shape[0]
    coeffs = scales * jax.lax.complex(
        jax.random.normal(k_re, (n_freq, *shape)), jax.random.normal(k_im, (n_freq, *shape))
    )
    return jnp.fft.irfft(coeffs, n=length, axis=0) / marginal_std(length, exponent)
