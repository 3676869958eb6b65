"""Coloured exploration noise: exact N(0, 1) marginals and the spectrum's autocorrelation."""
import jax
import numpy as np
import pytest

from domcur_jax import noise


def autocorrelation_from_spectrum(length: int, exponent: float, max_lag: int) -> np.ndarray:
    """rho(tau) of the circular process, by the Wiener-Khinchin sum over all T frequencies
    written out with cosines (independent of the FFT used to draw the noise)."""
    freqs = np.arange(length)
    f = np.minimum(freqs, length - freqs) / length  # |frequency| of each DFT bin
    f[0] = 1.0 / length
    power = f ** (-exponent)  # E|X_k|^2 up to a constant, the same for all bins of one |f|
    lags = np.arange(max_lag + 1)[:, None]
    cov = np.sum(power[None, :] * np.cos(2 * np.pi * freqs[None, :] * lags / length), axis=1)
    return cov / cov[0]


@pytest.mark.parametrize("length", [100, 101])
@pytest.mark.parametrize("exponent", [0.5, 1.0, 2.0])
def test_every_step_is_standard_normal_and_lags_follow_the_spectrum(length, exponent):
    samples = 40_000
    x = np.asarray(noise.coloured_normal(jax.random.PRNGKey(0), exponent, length, (samples,)), np.float64)
    assert x.shape == (length, samples)
    # Each step's mean and variance: standard errors 1/sqrt(n) and sqrt(2/n).
    assert np.max(np.abs(x.mean(axis=1))) < 5 / np.sqrt(samples)
    assert np.max(np.abs(x.var(axis=1) - 1.0)) < 5 * np.sqrt(2 / samples)
    expected = autocorrelation_from_spectrum(length, exponent, 5)
    for lag in range(1, 6):
        empirical = np.mean(x[lag:] * x[:-lag])
        assert empirical == pytest.approx(expected[lag], abs=0.01), lag
    assert expected[1] > 0.3  # the noise really is correlated at these exponents


def test_exponent_zero_is_plain_white_noise():
    key = jax.random.PRNGKey(3)
    np.testing.assert_array_equal(noise.coloured_normal(key, 0.0, 50, (4, 2)), jax.random.normal(key, (50, 4, 2)))
    # The spectral path with a vanishing exponent is white too (flat spectrum).
    x = np.asarray(noise.coloured_normal(key, 1e-9, 64, (40_000,)))
    assert abs(np.mean(x[1:] * x[:-1])) < 0.01
    assert np.var(x) == pytest.approx(1.0, abs=0.01)


def test_marginal_std_matches_the_fft_draw_without_normalisation():
    # The closed-form std equals the std of an un-normalised irfft draw, by Monte Carlo.
    length, exponent = 30, 1.5
    scales = noise.spectrum_scales(length, exponent)
    rng = np.random.default_rng(0)
    coeffs = scales[:, None] * (rng.normal(size=(len(scales), 50_000)) + 1j * rng.normal(size=(len(scales), 50_000)))
    raw = np.fft.irfft(coeffs, n=length, axis=0)
    assert raw.std() == pytest.approx(noise.marginal_std(length, exponent), rel=0.01)


@pytest.mark.parametrize("length, exponent, message", [(0, 1.0, "length must be >= 1"), (10, -1.0, "exponent must be >= 0"), (10, float("nan"), "exponent must be >= 0")])
def test_bad_arguments_are_refused(length, exponent, message):
    with pytest.raises(ValueError, match=message):
        noise.spectrum_scales(length, exponent)
