"""Exact Bayes posterior over xi in SpotsAndHoneypots (spots only; docs/architecture.md, "Evaluation").

Observation law (``envs/spots.py``, ``SpotsAndHoneypots.alpha_mean_and_var``): the observation
s_t = (x, y, alpha) carries the position the agent is at after step t and an alpha drawn *at
that position*. With d the distance to the centre of spot i and rho the spot radius,

    inside spot i:  alpha ~ N((1 - d/rho) * xi_i, spot_noise_var)
    honeypot:       alpha = (1 - d/r) * eps, eps ~ N(0, honeypot_noise_var)   (no xi in it)
    elsewhere:      alpha ~ N(0, background_noise_var)                       (no xi in it)

and the prior is xi ~ U(xi_low, xi_high)^3 with independent components. Each observation
is linear-Gaussian in at most one component (the spots do not overlap), so the posterior
factorises over the components and each factor is the Gaussian likelihood

    precision_i = sum_t w_ti^2 / var_t,   loc_i = (sum_t w_ti * alpha_t / var_t) / precision_i

(w_ti = 1 - d_ti/rho over the observations inside spot i) truncated to the prior box
[xi_low, xi_high]: a truncated normal, in closed form. A component no observation informs
has precision 0 and its posterior is the prior, the uniform density 1/(xi_high - xi_low).

Choices where the spec is silent:

- **Which observations count.** "The first n transitions" (s_0, a_0, s_1), ...,
  (s_{n-1}, a_{n-1}, s_n) contain the states s_0 .. s_n, i.e. ``obs[0..n]``, and every one of
  them goes through the *same* rule: it informs xi_i exactly when its position lies in spot i.
  The reset observation ``obs[0]`` is therefore included; with the default geometry it is
  taken at (0, 0), outside every region, and contributes nothing (so the result equals the
  one from ``obs[1..n]``), but an environment override that puts the start inside a spot is
  handled correctly. ``n = 0`` is allowed and uses the reset observation only.
- **The law comes from the environment.** The loadings w_ti and variances var_t are read from
  ``env.alpha_mean_and_var`` (w as the Jacobian of the alpha mean with respect to xi, which is
  exact because that mean is linear in xi; any xi-free offset is subtracted), and regions
  from ``env.region`` applied to the recorded positions -- the same float32 arithmetic the
  environment used when it drew alpha. Observations with w = 0 (honeypot, background) are
  skipped even where their variance is 0, so no 0/0 can appear.
- **Numerics.** ``log_prob`` works in standardised units and never forms a difference of
  large squares or of nearly equal CDFs: the box is reflected so that the Gaussian's mode lies
  at or above the box centre (b, the upper end, is then the end nearer the mode); the
  normaliser Phi(b) - Phi(a) is computed as log Phi(b) + log(1 - exp(log Phi(a) - log Phi(b)))
  with log Phi(x) = g(x) - x^2/2 and g(x) = log(erfcx(-x/sqrt 2)/2) for x <= 0
  (``jax.scipy.special.erfcx``, and its asymptotic series beyond the range where jax's float32
  erfcx underflows), so tails thousands of standard deviations out stay accurate; and where
  the box is narrow in standardised units (h = (high - low) * sqrt(precision) <= 0.1 and
  h * |centre offset| <= 0.5, which includes precision 0) a fourth-order expansion of the
  normaliser around the box centre is used instead, which tends continuously to the uniform
  density (precision 0 gives exactly -log(high - low) inside the box). In float32 the log
  density is accurate to about 1e-6 relative (checked against a float64 reference for
  precisions 0 and 1e-14 .. 1e12, loc inside, just outside and up to 1e9 outside the box);
  points outside the closed box get -inf.
- Everything is pure JAX and jit/vmap-able (the public functions are jitted themselves, so
  eager calls compile once per shape). ``posterior`` takes ``n`` as a Python int (then
  checked: 0 <= n <= T, else ValueError) or as a traced integer (then not checked; a traced
  n >= T uses the whole episode). ``mean_log_likelihood`` checks its static ``ns`` and jits.
"""
from __future__ import annotations

import functools
import math
import operator
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from jax.scipy.special import erfcx, log_ndtr

DEFAULT_NS: tuple[int, ...] = (10, 20, 50, 100, 200, 500)

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_LOG_HALF = math.log(0.5)
_LN2 = math.log(2.0)
_SQRT_HALF = math.sqrt(0.5)
# Narrow-box expansion is used when h <= _SERIES_H and h * |m| <= _SERIES_HM (see docstring);
# its truncation error there is below 1e-7 relative.
_SERIES_H = 0.1
_SERIES_HM = 0.5


@struct.dataclass
class TruncatedNormalPosterior:
    """Per-component posterior over xi: N(loc, 1/precision) truncated to [low, high].

    All fields have shape (..., xi_size) (leading axes from vmap).
      loc:       mean of the untruncated Gaussian likelihood (0 where count == 0; it may lie
                 outside the box, the truncation takes care of that)
      precision: sum of w^2 / var over the informative observations; 0 -> uniform posterior
      low, high: the prior box (env.xi_low, env.xi_high)
      count:     int32 number of observations that informed the component
    """

    loc: jax.Array
    precision: jax.Array
    low: jax.Array
    high: jax.Array
    count: jax.Array

    @property
    def scale(self) -> jax.Array:
        """Standard deviation of the untruncated Gaussian (inf where precision == 0)."""
        positive = self.precision > 0
        return jnp.where(positive, jax.lax.rsqrt(jnp.where(positive, self.precision, 1.0)), jnp.inf)


# --- building the posterior ----------------------------------------------------------------


def _check_n(n: int, T: int, what: str = "posterior") -> None:
    if n < 0 or n > T:
        raise ValueError(
            f"{what}: n={n} transitions requested but the episode has T={T} transitions "
            f"(obs holds T+1={T + 1} observations); n must satisfy 0 <= n <= T"
        )


def observation_terms(env, obs: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Each observation's terms of the posterior, obs (M, 3) -> three (M, xi_size) arrays:
    w^2/var (precision), w*(alpha - offset)/var (precision times location) and whether it informs."""
    positions, alpha = obs[:, :2], obs[:, 2]
    zeros = jnp.zeros(env.xi_size, obs.dtype)

    def one(position, a):
        offset, var = env.alpha_mean_and_var(position, zeros)
        w = jax.jacfwd(lambda xi: env.alpha_mean_and_var(position, xi)[0])(zeros)
        informs = w != 0
        safe_var = jnp.where(informs, var, 1.0)
        info = jnp.where(informs, w * w / safe_var, 0.0)
        shift = jnp.where(informs, w * (a - offset) / safe_var, 0.0)
        return info, shift, informs

    return jax.vmap(one)(positions, alpha)


def posterior(env, obs: jax.Array, n) -> TruncatedNormalPosterior:
    """Exact posterior over xi after the first ``n`` transitions of one episode.

    env: a SpotsAndHoneypots (anything with ``alpha_mean_and_var``, ``xi_size``, ``xi_low``,
         ``xi_high`` and the same linear-Gaussian, one-component-per-observation law).
    obs: (T+1, 3) the episode's observations as the env emits them: obs[0] after the reset,
         obs[t] after step t.
    n:   number of transitions; observations obs[0..n] are used (the reset observation counts
         by the same region rule as all others -- see the module docstring). A Python int is
         checked (0 <= n <= T, else ValueError); a traced int is not.
    """
    obs = jnp.asarray(obs)
    if obs.ndim != 2 or obs.shape[-1] < 3:
        raise ValueError(f"posterior: obs must have shape (T+1, 3), got {obs.shape}")
    T = obs.shape[0] - 1
    if not isinstance(n, jax.core.Tracer):
        n = int(n)
        _check_n(n, T)
    return _posterior(env, obs, jnp.asarray(n, jnp.int32))


@functools.partial(jax.jit, static_argnums=0)
def _posterior(env, obs: jax.Array, n: jax.Array) -> TruncatedNormalPosterior:
    T = obs.shape[0] - 1
    info, shift, informs = observation_terms(env, obs)
    used = (jnp.arange(T + 1) <= n)[:, None]
    precision = jnp.sum(jnp.where(used, info, 0.0), axis=0)
    total_shift = jnp.sum(jnp.where(used, shift, 0.0), axis=0)
    count = jnp.sum(used & informs, axis=0).astype(jnp.int32)
    loc = jnp.where(precision > 0, total_shift / jnp.where(precision > 0, precision, 1.0), 0.0)
    low = jnp.full_like(precision, env.xi_low)
    high = jnp.full_like(precision, env.xi_high)
    return TruncatedNormalPosterior(loc=loc, precision=precision, low=low, high=high, count=count)


# --- densities -----------------------------------------------------------------------------


# jax's float32 erfcx underflows to 0 for arguments in about [9.19, 9.42] (jax 0.10); above
# _ERFCX_SERIES_Z we use its asymptotic series instead (truncation error < 1e-9 there).
_ERFCX_SERIES_Z = 9.0
_ERFCX_TERMS = 6


def _tail_series(inv_x2: jax.Array) -> tuple[jax.Array, jax.Array]:
    """S = sum_k (-1)^k (2k-1)!! / x^(2k) (k = 0..5) and 1 - S, for |x| >= 9 sqrt 2."""
    term = jnp.ones_like(inv_x2)
    one_minus_s = jnp.zeros_like(inv_x2)
    for k in range(1, _ERFCX_TERMS):
        term = -term * (2 * k - 1) * inv_x2
        one_minus_s = one_minus_s - term
    return 1.0 - one_minus_s, one_minus_s


def _g(x: jax.Array) -> jax.Array:
    """g(x) = log Phi(x) + x^2/2 for x <= 0 (callers clip x to <= 0), accurate far into the tail.

    g(x) = log(erfcx(-x/sqrt 2) / 2); for -x/sqrt 2 > 9 the asymptotic series
    g(x) = -log(-x) - log(2 pi)/2 + log S(x) is used.
    """
    z = -x * _SQRT_HALF
    near = _LOG_HALF + jnp.log(erfcx(jnp.minimum(z, _ERFCX_SERIES_Z)))
    x_far = jnp.minimum(x, -_ERFCX_SERIES_Z / _SQRT_HALF)
    series, _ = _tail_series(1.0 / (x_far * x_far))
    far = -jnp.log(-x_far) - _HALF_LOG_2PI + jnp.log(series)
    return jnp.where(z > _ERFCX_SERIES_Z, far, near)


def _g_difference(a, b, h, g_a, g_b) -> jax.Array:
    """g(a) - g(b) for a < b <= 0, h = b - a; in the far tail -log1p(h/-b) + log S(a) - log S(b).

    (There g(a) and g(b) are nearly equal and their float32 difference would be noise when
    the box is narrow relative to its distance from the mode.)
    """
    far_x = -_ERFCX_SERIES_Z / _SQRT_HALF
    a_far, b_far = jnp.minimum(a, far_x), jnp.minimum(b, far_x)
    s_a, one_minus_s_a = _tail_series(1.0 / (a_far * a_far))
    s_b, one_minus_s_b = _tail_series(1.0 / (b_far * b_far))
    far = -jnp.log1p(h / -b_far) + jnp.log1p((one_minus_s_b - one_minus_s_a) / s_b)
    return jnp.where(b < far_x, far, g_a - g_b)


def _mills_plus_x(x: jax.Array, g_x: jax.Array) -> jax.Array:
    """phi(x)/Phi(x) + x for x <= 0 (>= 0, ~1/|x| in the tail), without cancellation."""
    direct = jnp.exp(-_HALF_LOG_2PI - g_x) + x
    x_far = jnp.minimum(x, -_ERFCX_SERIES_Z / _SQRT_HALF)
    series, one_minus_s = _tail_series(1.0 / (x_far * x_far))
    far = -x_far * one_minus_s / series
    return jnp.where(-x * _SQRT_HALF > _ERFCX_SERIES_Z, far, direct)


def _log1mexp(x: jax.Array) -> jax.Array:
    """log(1 - exp(x)) for x < 0, stable at both ends."""
    return jnp.where(x > -_LN2, jnp.log(-jnp.expm1(x)), jnp.log1p(-jnp.exp(x)))


def _frame(post: TruncatedNormalPosterior):
    """Quantities shared by log_prob and mean, in standardised, reflected units."""
    prec, loc, low, high = post.precision, post.loc, post.low, post.high
    width = high - low
    mid = 0.5 * (low + high)
    m_orig = (mid - loc) * jnp.sqrt(prec)  # box centre in standard units
    h = width * jnp.sqrt(prec)  # box width in standard units
    series = (h <= _SERIES_H) & (h * jnp.abs(m_orig) <= _SERIES_HM)

    # Direct branch (only selected where h > 0, so precision > 0 there); safe values elsewhere.
    p_d = jnp.where(series, 1.0, prec)
    sp = jnp.sqrt(p_d)
    flip = loc < mid  # reflect so that the mode lies at or above the box centre
    sign = jnp.where(flip, -1.0, 1.0)
    near = jnp.where(flip, low, high)  # the box end nearer the mode
    far_end = jnp.where(flip, high, low)
    h_d = width * sp
    m_d = -jnp.abs(mid - loc) * sp  # reflected box centre, <= 0
    # the reflected box [a, b] = [m_d - h_d/2, m_d + h_d/2], each end from its own distance
    a = sign * (far_end - loc) * sp  # < 0
    b = sign * (near - loc) * sp
    b_neg = b <= 0
    g_a = _g(jnp.minimum(a, 0.0))
    g_b = _g(jnp.minimum(b, 0.0))
    log_phi_b_pos = log_ndtr(jnp.maximum(b, 0.0))  # used where b > 0 (box straddles the mode)
    # D = log Phi(a) - log Phi(b) < 0
    g_diff = _g_difference(a, jnp.minimum(b, 0.0), h_d, g_a, g_b)  # used where b <= 0
    diff = jnp.where(b_neg, h_d * m_d + g_diff, (g_a - 0.5 * a * a) - log_phi_b_pos)
    diff = jnp.minimum(diff, -jnp.finfo(diff.dtype).tiny)
    log1m = _log1mexp(diff)
    # series coefficients: Z = h phi(m) (1 + c2 + c4 + O(h^6))
    m2h2 = (h * m_orig) ** 2
    h2 = h * h
    corr = (m2h2 - h2) / 24.0 + (m2h2 * m2h2 - 6.0 * m2h2 * h2 + 3.0 * h2 * h2) / 1920.0
    return dict(
        prec=prec, loc=loc, low=low, high=high, width=width, mid=mid, series=series,
        sp=sp, sign=sign, near=near, h_d=h_d, m_d=m_d, b=b, b_neg=b_neg, g_b=g_b,
        g_diff=g_diff, diff=diff, log_phi_b_pos=log_phi_b_pos, log1m=log1m, corr=corr,
        m2h2=m2h2, h2=h2,
    )


@jax.jit
def component_log_prob(post: TruncatedNormalPosterior, xi: jax.Array) -> jax.Array:
    """Per-component log density, shape broadcast(post.loc, xi); -inf outside [low, high]."""
    f = _frame(post)
    x = jnp.asarray(xi, f["loc"].dtype)
    # narrow box: -log W - (u^2 - m^2)/2 - log(1 + corr), with u^2 - m^2 in product form
    series_lp = (
        -jnp.log(f["width"])
        - 0.5 * f["prec"] * (x - f["mid"]) * (x + f["mid"] - 2.0 * f["loc"])
        - jnp.log1p(f["corr"])
    )
    # direct: log N(u) - log Z with -u^2/2 - log Phi(b) free of cancellation
    sign, sp, near, loc = f["sign"], f["sp"], f["near"], f["loc"]
    u = sign * (x - loc) * sp
    u_minus_b = sign * (x - near) * sp  # <= 0 where b <= 0 (x in the box)
    u_plus_b = u_minus_b + 2.0 * f["b"]  # a sum of two terms <= 0 there: no cancellation
    c = jnp.where(
        f["b_neg"], -0.5 * u_minus_b * u_plus_b - f["g_b"], -0.5 * u * u - f["log_phi_b_pos"]
    )
    direct_lp = 0.5 * jnp.log(sp * sp) - _HALF_LOG_2PI + c - f["log1m"]
    lp = jnp.where(f["series"], series_lp, direct_lp)
    inside = (x >= f["low"]) & (x <= f["high"])
    return jnp.where(inside, lp, -jnp.inf)


@jax.jit
def log_prob(post: TruncatedNormalPosterior, xi: jax.Array) -> jax.Array:
    """log p(xi | data): the sum over the components of ``component_log_prob``.

    xi has shape (..., xi_size) broadcastable against the posterior's fields; the result drops
    the last axis. -inf if any component lies outside the prior box.
    """
    return jnp.sum(component_log_prob(post, xi), axis=-1)


@jax.jit
def mean(post: TruncatedNormalPosterior) -> jax.Array:
    """Posterior mean of xi per component (the box centre for an uninformed component).

    Closed form, evaluated in the reflected standard frame (box [a, b], a + b <= 0, mode at 0):
    where the box straddles the mode (b > 0), E = loc + sign * sigma * E[u] with
    E[u] = -(phi(b)/Z) (1 - exp(h m)); where it lies wholly on one side (b <= 0), the mean is
    measured from the nearer end, E = near - sign * sigma * E[b - u] with
    E[b - u] = (phi(b)/Phi(b) + b) + (phi(b)/Phi(b)) (k - 1), k = (1 - e^{h m}) / (1 - e^D),
    both terms free of cancellation (so a loc far outside the box costs no accuracy). Narrow
    boxes use mid + (loc - mid) p W^2/12 (1 + (m^2 - 3) h^2/40) / (1 + c2 + c4). In float32 the
    absolute error is about 1e-6 * (1 + min(sigma, W)), growing to a few 1e-6 * sigma only
    when loc lies many sigma outside the box with sigma > W (the float32 erfcx sets the floor).
    """
    f = _frame(post)
    series_mean = f["mid"] + (f["loc"] - f["mid"]) * f["prec"] * f["width"] ** 2 / 12.0 * (
        1.0 + (f["m2h2"] - 3.0 * f["h2"]) / 40.0
    ) / (1.0 + f["corr"])
    b, hm = f["b"], f["h_d"] * f["m_d"]
    # straddling: E[u] relative to the mode
    log_ratio = -0.5 * b * b - _HALF_LOG_2PI - f["log_phi_b_pos"] - f["log1m"]
    e_u = -jnp.exp(log_ratio) * (-jnp.expm1(hm))
    straddle_mean = f["loc"] + f["sign"] * e_u / f["sp"]
    # one-sided: E[b - u] relative to the nearer end
    b_neg = jnp.minimum(b, 0.0)
    mills = jnp.exp(-_HALF_LOG_2PI - f["g_b"])
    k_minus_1 = jnp.exp(hm) * jnp.expm1(f["g_diff"]) / (-jnp.expm1(f["diff"]))
    e_b_minus_u = _mills_plus_x(b_neg, f["g_b"]) + mills * k_minus_1
    one_sided_mean = f["near"] - f["sign"] * e_b_minus_u / f["sp"]
    direct_mean = jnp.where(f["b_neg"], one_sided_mean, straddle_mean)
    return jnp.where(f["series"], series_mean, direct_mean)


# --- the evaluation ------------------------------------------------------------------------


def _check_batch(obs_batch, xi_batch, ns, weights, what):
    if obs_batch.ndim != 3 or obs_batch.shape[-1] < 3:
        raise ValueError(f"{what}: obs_batch must have shape (B, T+1, 3), got {obs_batch.shape}")
    if xi_batch.ndim != 2 or xi_batch.shape[0] != obs_batch.shape[0]:
        raise ValueError(
            f"{what}: xi_batch must have shape (B, xi_size) with B={obs_batch.shape[0]}, "
            f"got {xi_batch.shape}"
        )
    if weights is not None and np.shape(weights) != (obs_batch.shape[0],):
        raise ValueError(
            f"{what}: weights must have shape (B,)=({obs_batch.shape[0]},), got {np.shape(weights)}"
        )
    T = obs_batch.shape[1] - 1
    ns = tuple(operator.index(n) for n in ns)  # integers only (TypeError for 10.5)
    if not ns:
        raise ValueError(f"{what}: ns is empty")
    bad = [n for n in ns if n < 0 or n > T]
    if bad:
        raise ValueError(
            f"{what}: n={bad[0] if len(bad) == 1 else bad} exceeds the episode: the episodes have "
            f"T={T} transitions (obs_batch has T+1={T + 1} observations each) and every n in ns "
            f"must satisfy 0 <= n <= T"
        )
    return ns


@functools.partial(jax.jit, static_argnums=(0, 3))
def _log_likelihoods(env, obs_batch, xi_batch, ns):
    ns_arr = jnp.asarray(ns, jnp.int32)

    def episode(obs, xi):
        return jax.vmap(lambda n: log_prob(posterior(env, obs, n), xi))(ns_arr)

    return jax.vmap(episode)(obs_batch, xi_batch)


def log_likelihoods(env, obs_batch, xi_batch, ns: Sequence[int] = DEFAULT_NS) -> jax.Array:
    """Per-episode log p(xi_true | first n transitions): shape (B, len(ns)) (for spreads).

    Same arguments and checks as ``mean_log_likelihood``.
    """
    obs_batch, xi_batch = jnp.asarray(obs_batch), jnp.asarray(xi_batch)
    ns = _check_batch(obs_batch, xi_batch, ns, None, "log_likelihoods")
    return _log_likelihoods(env, obs_batch, xi_batch.astype(obs_batch.dtype), ns)


def mean_log_likelihood(
    env, obs_batch, xi_batch, ns: Sequence[int] = DEFAULT_NS, weights=None
) -> jax.Array:
    """Mean over episodes of log p(xi_true | first n transitions), one value per n in ``ns``.

    obs_batch: (B, T+1, 3) episodes as the env emits them (obs[:, 0] after the reset).
    xi_batch:  (B, 3) each episode's true xi.
    ns:        static transition counts; each must satisfy 0 <= n <= T, else one ValueError
               names the offending n and T.
    weights:   optional (B,) episode weights (as in ``TransitionDataset``); default equal.
    Returns an array of shape (len(ns),) (-inf if some true xi lies outside the prior box).
    Jitted (env and ns static).
    """
    obs_batch, xi_batch = jnp.asarray(obs_batch), jnp.asarray(xi_batch)
    ns = _check_batch(obs_batch, xi_batch, ns, weights, "mean_log_likelihood")
    ll = _log_likelihoods(env, obs_batch, xi_batch.astype(obs_batch.dtype), ns)
    if weights is None:
        return jnp.mean(ll, axis=0)
    w = jnp.asarray(weights, ll.dtype)[:, None]
    return jnp.sum(jnp.where(w > 0, w * ll, 0.0), axis=0) / jnp.sum(w)


__all__ = [
    "DEFAULT_NS",
    "TruncatedNormalPosterior",
    "component_log_prob",
    "log_likelihoods",
    "log_prob",
    "mean",
    "mean_log_likelihood",
    "observation_terms",
    "posterior",
]
