"""Table II's protocol (``domcur_jax.evaluation.table2``), every env: a context model adapts on
the first n transitions of the collector's episode and predicts reference transitions drawn in
that episode's domain; the reference sees the episodes' xi, never their transitions.

On synthetic arrays: a toy domain where what each collector's context can tell is known, the
reference transitions' draw and the reference's domains; then the episodic references on spots
(no MJX): their episodes follow the law of the domains asked for.
"""
import jax
import numpy as np
import pytest

from domcur_jax.evaluation import context_prediction as cp
from domcur_jax.evaluation import table2
from domcur_jax.evaluation.dataset import TransitionDataset

# --- a toy domain: s' = a + xi * [s > 0], xi = +-1 ------------------------------------------
# The xi-dependent bump happens only where s > 0. The "blind" collector stays at s < 0, so its
# context says nothing about xi; the "informative" one stays at s > 0, so one transition shows
# xi. The reference visits both sides (s_t in about [-2, 2]).
T, K = 8, 16


def _episodes(xi, key, action_low, action_high, s0):
    """Chained toy episodes, one per xi, actions uniform in [action_low, action_high]."""
    n = xi.shape[0]
    actions = np.asarray(jax.random.uniform(key, (n, T, 1), minval=action_low, maxval=action_high), np.float32)
    obs = np.empty((n, T + 1, 1), np.float32)
    obs[:, 0, 0] = s0
    for t in range(T):
        obs[:, t + 1, 0] = actions[:, t, 0] + xi[:, 0] * (obs[:, t, 0] > 0)
    return TransitionDataset(obs, actions, np.asarray(xi, np.float32))


def _toy_reference(xi, key):
    return _episodes(np.asarray(xi), key, -1.0, 1.0, 0.5)


def _xi(n, seed):
    return np.where(np.random.default_rng(seed).random((n, 1)) < 0.5, -1.0, 1.0).astype(np.float32)


def _collector(n, seed, informative):
    low, high, s0 = (2.0, 3.0, 1.0) if informative else (-3.0, -2.0, -1.0)
    return _episodes(_xi(n, seed), jax.random.PRNGKey(seed), low, high, s0)


CONFIG = cp.ContextPredictionConfig(pre_hidden=(32,), lstm_size=8, post_hidden=(64, 64), steps=300, batch_size=64,
                                    learning_rate=3e-3, eval_every=100, seed=0)
SETTINGS = table2.Table2Settings(train_targets=K, test_targets=K, after=T)


@pytest.fixture(scope="module")
def toy_records():
    """Table II of the blind and the informative collector on the toy domain (one seed)."""
    reference = table2.episode_reference(_toy_reference)
    out = {}
    for name, informative in (("blind", False), ("informative", True)):
        train, held = _collector(256, 1, informative), _collector(128, 2, informative)
        out[name] = table2.evaluate_collector(train, held, reference, CONFIG, seed=0, settings=SETTINGS)
    return out


def test_table2_on_a_toy_domain_where_the_answer_is_known(toy_records):
    # A target's error is (xi - guess)^2 where s > 0 (about half the reference transitions), 0
    # elsewhere. Without information about xi = +-1 the best guess is 0: error 1 x P(s > 0).
    blind, informative = toy_records["blind"], toy_records["informative"]
    lengths = blind["curve_lengths"]
    assert lengths == [0, 1, 2, 5, 8] and blind["error_after"] == blind["error_vs_n"][-1]
    # The blind collector's context carries nothing about xi: no model beats the xi-blind guess.
    assert min(blind["error_vs_n"]) > 0.35
    # The informative one: the same before any transition, close to 0 after one.
    assert informative["error_vs_n"][0] > 0.35
    assert informative["error_vs_n"][1] < 0.1 and informative["error_after"] < 0.1
    assert informative["error_after"] < 0.2 * blind["error_after"]
    assert len(informative["error_by_dim"]) == 1
    assert informative["error_by_dim"][0] == pytest.approx(informative["error_after"], rel=1e-6)


def test_the_reference_sees_the_episodes_domains_and_nothing_else():
    seen = []

    def reference(xi, key, count):
        seen.append((np.asarray(xi), count))
        return table2.episode_reference(_toy_reference)(xi, key, count)

    train, held = _collector(16, 3, True), _collector(8, 4, True)
    small = cp.ContextPredictionConfig(pre_hidden=(4,), lstm_size=2, post_hidden=(4,), steps=2, batch_size=8)
    table2.evaluate_collector(train, held, reference, small, seed=0, settings=table2.Table2Settings(3, 5, 4))
    assert len(seen) == 2
    np.testing.assert_array_equal(seen[0][0], train.xi)
    np.testing.assert_array_equal(seen[1][0], held.xi)
    assert (seen[0][1], seen[1][1]) == (3, 5)
    with pytest.raises(ValueError, match="after=9 needs 0 <= after <= T = 8"):
        table2.evaluate_collector(train, held, reference, small, seed=0, settings=table2.Table2Settings(after=9))


# --- the reference transitions' draw ---------------------------------------------------------


def _numbered(n, t):
    """Episodes whose every entry names itself: obs[i, t] = 100 i + t, actions[i, t] = -(100 i + t)."""
    steps = 100 * np.arange(n)[:, None] + np.arange(t + 1)[None]
    return TransitionDataset(steps[..., None].astype(np.float32), -steps[:, :-1, None].astype(np.float32),
                             np.arange(n, dtype=np.float32)[:, None])


def test_draw_transitions_takes_distinct_transitions_of_each_episode():
    episodes = _numbered(3, 10)
    targets = table2.draw_transitions(episodes, jax.random.PRNGKey(0), 4)
    assert targets.obs.shape == (3, 4, 1) and targets.actions.shape == (3, 4, 1)
    i, t = np.divmod(targets.obs[..., 0].astype(int), 100)
    np.testing.assert_array_equal(i, np.repeat(np.arange(3)[:, None], 4, axis=1))  # episode i's own
    np.testing.assert_array_equal(targets.actions[..., 0], -targets.obs[..., 0])  # a_t of the same step
    np.testing.assert_array_equal(targets.next_obs, targets.obs + 1)  # s_{t+1}
    assert all(len(set(row)) == 4 for row in t) and t.min() >= 0 and t.max() <= 9
    # episode i's steps depend on the key and i only: the same draw for another set of episodes
    other = table2.draw_transitions(_numbered(5, 10), jax.random.PRNGKey(0), 4)
    np.testing.assert_array_equal(other.obs[:3], targets.obs)
    # more than T asked: every transition once
    every = table2.draw_transitions(episodes, jax.random.PRNGKey(1), 50)
    assert every.count == 10 and all(sorted(row) == list(range(10)) for row in np.divmod(every.obs[..., 0], 100)[1])
    with pytest.raises(ValueError, match="count must be >= 1"):
        table2.draw_transitions(episodes, jax.random.PRNGKey(0), 0)


def test_episode_reference_refuses_episodes_of_other_domains():
    xi = np.array([[1.0], [-1.0]], np.float32)
    targets = table2.episode_reference(_toy_reference)(xi, jax.random.PRNGKey(0), 3)
    assert targets.obs.shape == (2, 3, 1)
    swapped = table2.episode_reference(lambda xi, key: _toy_reference(np.asarray(xi)[::-1], key))
    with pytest.raises(ValueError, match="not in the domains asked for"):
        swapped(xi, jax.random.PRNGKey(0), 3)


def test_curve_lengths_reach_past_100_for_long_contexts():
    assert table2.curve_lengths(250, 50) == [0, 1, 2, 5, 10, 20, 30, 40, 50, 60, 70, 80, 90, 100, 150, 200, 250]


# --- episodic references run in the domains asked for (spots: alpha's law shows xi) ----------


def test_policy_and_random_references_run_in_the_domains_asked_for():
    import dataclasses

    import jax.numpy as jnp

    import envs
    from domcur_jax.train import make_train
    from experiments.configs import presets

    env = envs.make("spots", episode_length=100)
    config = dataclasses.replace(presets.get("spots", "cpu").train, method="domain_curiosity", num_envs=8)
    ts = make_train(env, config, buffer_episodes=16)[0](jax.random.PRNGKey(0))
    xi = np.tile(np.array([[9.0, -9.0, 9.0], [-9.0, 9.0, -9.0]], np.float32), (4, 1))  # (8, 3)

    def z_scores(episodes, domains):
        """|alpha - its mean| / its std at every step, under the law of ``domains``."""
        pos, alpha = jnp.asarray(episodes.obs[:, 1:, :2]), np.asarray(episodes.obs[:, 1:, 2])
        law = jax.vmap(lambda p, x: jax.vmap(lambda q: env.alpha_mean_and_var(q, x))(p))
        mean, var = law(pos, jnp.asarray(domains))
        return np.abs(alpha - np.asarray(mean)) / np.sqrt(np.asarray(var))

    for in_domains in (table2.policy_in_domains(env, config, ts, batch_size=8),
                       table2.random_in_domains(env, 10.0, batch_size=8)):
        episodes = in_domains(xi, jax.random.PRNGKey(0))
        np.testing.assert_array_equal(episodes.xi, xi)
        assert z_scores(episodes, xi).max() < 6  # every alpha drawn from the asked-for domain's law
        assert z_scores(episodes, -xi).max() > 6  # and not from another's
