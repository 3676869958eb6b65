"""The fused training iteration: Algorithm 1 of the paper for ``num_envs`` episodes at once.

``make_train(env, config) -> (init_fn, train_step)``. One ``train_step(ts)`` call

1. samples xi for every episode, resets the environments and sets beliefs to the prior;
2. scans the episode: sample a ~ pi(a|s); step; eps_pre with phi_t; phi_{t+1} = U(phi_t,
   s, a, s'); eps_post with phi_{t+1};
3. turns the errors into rewards (``domcur_jax.rewards``) and, after the model-only
   warm-up (``model_warmup`` iterations, in which neither the policy nor the value
   network nor the return statistics change, so the warm-up does not depend on the
   method), updates the policy with PPO (clip coefficient ramped from 0);
4. pushes the episodes into the model's replay buffer and makes ``model_epochs`` passes
   of model updates on episodes sampled from it (paper Eq. 6); ``model_warmup_epochs``
   optionally sets a different number of passes for the model-only warm-up iterations.

Both functions are pure and jitted; ``jax.vmap(train_step)`` runs independent seeds.
Episodes whose state turns non-finite are masked out of PPO, the statistics and the
buffer, and counted in ``metrics["nonfinite_episodes"]`` (docs/architecture.md, "One iteration").

Choices where the paper is silent: the episode end is terminal for GAE (the belief
resets, so information gain is bounded by the episode); rewards are divided by a
running std of the discounted return; the policy sees the normalised state (or state
and belief with ``policy_input="state_belief"``); one model *pass* is
ceil(num_envs / 2 / model.batch_pairs) gradient steps, i.e. as many episodes as were
just collected; xi is sampled once per *pair* of episodes (env i and env i + num_envs/2),
so that the model can be trained with context and targets from different episodes of
the same xi (``domcur_jax.bkf``); each episode's xi is still a draw from p(xi); the
non-learned ``random`` collector still trains the model (so its model loss can be
compared) but has no policy update; ``task`` is PPO on the environment's own reward minus
the control/contact cost (the paper's task-policy baseline, e.g. FetchSlide), with the
model trained alongside on its data. The policy samples u unbounded (PPO's log-probs use
it); the env gets, the model is scored on and the buffer keeps a = action_limit *
clip(u, -1, 1), the action that was applied (docs/tuning.md#findbox says why it matters).
"""
from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from domcur_jax import batching, bkf, ppo, rewards
from domcur_jax.bkf import MODEL_CONTEXTS, ModelConfig
from domcur_jax.heads import PREDICTION_HEADS
from domcur_jax.buffer import EpisodeBuffer, device_memory_bytes, episode_bytes, fit_capacity
from domcur_jax.noise import coloured_normal
from domcur_jax.normalizer import RunningStats

METHODS = tuple(rewards.METHODS)
POLICY_INPUTS = ("state", "state_belief")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    method: str = "domain_curiosity"
    num_envs: int = 256
    ppo: ppo.PPOConfig = ppo.PPOConfig()
    model: ModelConfig = ModelConfig()
    curiosity_lambda: float = 1e4  # lambda of the domain-curiosity / curiosity term
    control_cost_coef: float = 1e-3  # c
    contact_cost_coef: float = 1.0  # c_f
    model_warmup: int = 20  # iterations with only model updates (no policy or value update)
    clip_ramp: int = 50  # iterations over which the clip goes from 0 to ppo.clip
    model_epochs: int = 4
    # Passes per iteration during the model-only warm-up (None: model_epochs). The warm-up
    # has no PPO cost, so extra passes there are cheap, and the model starts the policy
    # phase having learned more from the random-walk data.
    model_warmup_epochs: int | None = None
    # Fraction of each iteration's episode pairs that act with the random collector's
    # Gaussian actions (random_action_std) instead of the policy. Those episodes go into
    # the model buffer only: no PPO update, no policy statistics, no reported return. So
    # the model keeps seeing every region the policy has stopped visiting (on spots an
    # abandoned spot's r_cur turned negative as the model forgot it). 0 (the default) is
    # Algorithm 1 exactly; anything else departs from it.
    model_random_fraction: float = 0.0
    buffer_episodes: int = 25_000
    random_action_std: float = 10.0  # the random collector's sigma, in env action units
    policy_input: str = "state"
    env_batching: str = "auto"
    env_batching_chunk: int = 8
    reward_normalization: bool = True

    def __post_init__(self) -> None:
        rewards.method(self.method)  # an unknown method raises ValueError
        if self.model.context not in MODEL_CONTEXTS:
            raise ValueError(
                f"unknown model.context {self.model.context!r}; allowed: {', '.join(MODEL_CONTEXTS)}"
            )
        if self.model.prediction not in PREDICTION_HEADS:
            raise ValueError(
                f"unknown model.prediction {self.model.prediction!r}; allowed: {', '.join(PREDICTION_HEADS)}"
            )
        if self.policy_input not in POLICY_INPUTS:
            raise ValueError(
                f"unknown policy_input {self.policy_input!r}; allowed: {', '.join(POLICY_INPUTS)}"
            )
        if self.env_batching not in batching.BATCHING_MODES:
            raise ValueError(
                f"unknown env_batching {self.env_batching!r}; allowed: {', '.join(batching.BATCHING_MODES)}"
            )
        positive = {
            "num_envs": self.num_envs,
            "model_epochs": self.model_epochs,
            "buffer_episodes": self.buffer_episodes,
            "env_batching_chunk": self.env_batching_chunk,
            "ppo.epochs": self.ppo.epochs,
            "ppo.minibatches": self.ppo.minibatches,
            "model.latent_size": self.model.latent_size,
            "model.batch_pairs": self.model.batch_pairs,
            "model.num_beliefs": self.model.num_beliefs,
            "model.num_targets": self.model.num_targets,
        }
        for name, value in positive.items():
            if not isinstance(value, int) or value <= 0:
                raise ValueError(f"{name} must be a positive integer, got {value!r}")
        optional_positive = {
            "model_warmup_epochs": self.model_warmup_epochs,
            "model.causal_window": self.model.causal_window,
        }
        for name, value in optional_positive.items():
            if value is not None and (not isinstance(value, int) or value <= 0):
                raise ValueError(f"{name} must be a positive integer or None, got {value!r}")
        for name, value in {"model_warmup": self.model_warmup, "clip_ramp": self.clip_ramp}.items():
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be a non-negative integer, got {value!r}")
        if not 0.0 <= self.model_random_fraction < 1.0:
            raise ValueError(
                f"model_random_fraction must be in [0, 1), got {self.model_random_fraction!r}"
            )
        if self.method != "random" and self.model_random_pairs >= self.num_envs // 2:
            raise ValueError(
                f"model_random_fraction {self.model_random_fraction} leaves no episode pair to the policy "
                f"at num_envs={self.num_envs}"
            )
        if self.random_action_std <= 0:
            raise ValueError(f"random_action_std must be > 0, got {self.random_action_std!r}")
        if not self.ppo.noise_exponent >= 0:  # also rejects NaN
            raise ValueError(
                f"ppo.noise_exponent must be >= 0 (0: white noise), got {self.ppo.noise_exponent!r}"
            )
        if self.num_envs % 2:
            raise ValueError(
                f"num_envs must be even (episodes come in pairs sharing xi), got {self.num_envs}"
            )
        if self.buffer_episodes < self.num_envs:
            raise ValueError(
                f"buffer_episodes ({self.buffer_episodes}) must be >= num_envs ({self.num_envs})"
            )

    @property
    def model_random_pairs(self) -> int:
        """Episode pairs per iteration that the random collector plays for the model."""
        return round(self.model_random_fraction * self.num_envs / 2)

    def clip_at(self, iteration: jax.Array) -> jax.Array:
        """PPO clip coefficient: 0 during the warm-up, then a linear ramp to ppo.clip."""
        progress = (iteration - self.model_warmup + 1) / max(self.clip_ramp, 1)
        return self.ppo.clip * jnp.clip(progress, 0.0, 1.0)


@struct.dataclass
class TrainState:
    policy: ppo.PPOParams
    policy_opt: Any
    model: bkf.ModelParams
    model_opt: Any
    obs_stats: RunningStats  # normalises the policy's view of the state
    return_stats: RunningStats  # scale of discounted returns, for reward normalisation
    buffer: EpisodeBuffer
    rng: jax.Array
    iteration: jax.Array  # () int32, completed train_step calls
    nonfinite_episodes: jax.Array  # () int32, episodes masked out so far


@struct.dataclass
class Rollout:
    """One batch of episodes, time-major (T, B, ...) except where noted."""

    obs: jax.Array  # (T+1, B, obs_size)
    policy_inputs: jax.Array  # (T, B, input_size)
    actions: jax.Array  # (T, B, action_size) applied env actions a = limit * clip(u, -1, 1)
    unit_actions: jax.Array  # (T, B, action_size) sampled u, a = action_limit * u
    log_probs: jax.Array  # (T, B)
    eps_pre: jax.Array  # (T, B)
    eps_post: jax.Array  # (T, B)
    task_reward: jax.Array  # (T, B) the env's own reward (state.reward)
    info: dict  # the env's per-step info scalars, each (T, B): control_cost, contact_cost, ...
    done: jax.Array  # (T, B)
    xi: jax.Array  # (B, xi_size)

    @property
    def control_cost(self) -> jax.Array:
        return self.info["control_cost"]

    @property
    def contact_cost(self) -> jax.Array:
        return self.info["contact_cost"]


def make_model(env: Any, config: TrainConfig) -> bkf.BKF:
    return bkf.BKF.from_config(env.obs_size, env.action_size, config.model)


def policy_input_size(env: Any, config: TrainConfig) -> int:
    extra = 2 * config.model.latent_size if config.policy_input == "state_belief" else 0
    return env.obs_size + extra


def buffer_capacity(env: Any, config: TrainConfig) -> tuple[int, str | None]:
    """Episodes the model buffer holds on this device, and a message if sized down."""
    per_episode = episode_bytes(env.episode_length, env.obs_size, env.action_size)
    capacity, message = fit_capacity(config.buffer_episodes, per_episode, device_memory_bytes())
    if capacity < config.num_envs:
        raise ValueError(
            f"the model buffer fits only {capacity} episodes on this device, fewer than "
            f"num_envs={config.num_envs}; lower num_envs"
        )
    return capacity, message


def make_collect(
    env: Any, config: TrainConfig, num_envs: int | None = None
) -> Callable[..., Rollout]:
    """``collect(ts, key[, xi, random_envs]) -> Rollout``: Algorithm 1, lines 4-15.

    Used by ``train_step`` and, with another ``env`` (e.g. longer episodes) or
    ``num_envs``, to evaluate a trained policy the same way it was trained.
    ``random_envs`` ((num_envs,) bool, default none) marks episodes that take the random
    collector's actions instead of the policy's (``TrainConfig.model_random_fraction``).
    """
    num_envs = config.num_envs if num_envs is None else num_envs
    method = rewards.method(config.method)
    model = make_model(env, config)
    mode = batching.resolve(config.env_batching, env)
    env_reset = batching.batched(env.reset, mode, config.env_batching_chunk)
    env_step = batching.batched(env.step, mode, config.env_batching_chunk)
    sample_domain = jax.vmap(env.sample_domain)
    batched_observe = jax.vmap(model.observe, in_axes=(None, 0, 0, 0, 0))

    def policy_inputs(ts: TrainState, obs: jax.Array, belief: bkf.Belief) -> jax.Array:
        x = jnp.clip(ts.obs_stats.normalize(obs), -10.0, 10.0)
        if config.policy_input == "state_belief":
            x = jnp.concatenate([x, belief.mean, jnp.log(belief.var)], axis=-1)
        return x

    def random_actions(step_key: jax.Array) -> jax.Array:
        scale = config.random_action_std / env.action_limit
        return scale * jax.random.normal(step_key, (num_envs, env.action_size))

    def collect(
        ts: TrainState, key: jax.Array, xi: jax.Array | None = None, random_envs: jax.Array | None = None
    ) -> Rollout:
        k_xi, k_reset, k_act = jax.random.split(key, 3)
        if xi is None:
            xi = sample_domain(jax.random.split(k_xi, num_envs))  # line 4
        state = env_reset(jax.random.split(k_reset, num_envs), xi)  # line 5
        prior = model.prior(ts.model)  # line 6
        belief = jax.tree.map(lambda p: jnp.broadcast_to(p, (num_envs,) + p.shape), prior)

        def policy_actions(x: jax.Array, step_key: jax.Array, step_noise: jax.Array | None):
            if step_noise is None:  # white noise drawn per step (plain PPO)
                return ppo.sample_action(ts.policy, config.ppo, x, step_key)
            return ppo.action_from_noise(ts.policy, config.ppo, x, step_noise)

        def env_step_fn(carry, xs):
            state, belief = carry
            step_key, step_noise = xs
            x = policy_inputs(ts, state.obs, belief)
            if not method.learns_policy:
                u = random_actions(step_key)
                log_prob = jnp.zeros(num_envs)
            elif random_envs is None:
                u, log_prob = policy_actions(x, step_key, step_noise)  # line 8
            else:
                k_policy, k_random = jax.random.split(step_key)
                u, log_prob = policy_actions(x, k_policy, step_noise)
                u = jnp.where(random_envs[:, None], random_actions(k_random), u)
            # The model and the buffer see the applied (clipped) action, or the policy is
            # paid for steps the model was told wrongly about; PPO keeps the raw u.
            action = env.action_limit * jnp.clip(u, -1.0, 1.0)
            next_state = env_step(state, action)  # line 10
            s, s_next = state.obs, next_state.obs
            # lines 9, 11, 12: pre-update error, belief update, post-update error
            eps_pre, eps_post, next_belief = batched_observe(ts.model, belief, s, action, s_next)
            out = dict(
                obs=s, policy_inputs=x, actions=action, unit_actions=u, log_probs=log_prob,
                eps_pre=eps_pre, eps_post=eps_post,
                task_reward=next_state.reward, info=next_state.info, done=next_state.done,
            )
            return (next_state, next_belief), out

        step_keys = jax.random.split(k_act, env.episode_length)
        noise = None  # white: each step draws its own
        if config.ppo.noise_exponent > 0 and method.learns_policy:
            # One coloured sequence per episode and action dimension, drawn up front, from
            # the end of the model warm-up on; the warm-up keeps white noise, whose random
            # walks teach the model more (docs/tuning.md#ppo).
            coloured = coloured_normal(
                jax.random.fold_in(k_act, 1), config.ppo.noise_exponent, env.episode_length,
                (num_envs, env.action_size),
            )
            white = jax.random.normal(jax.random.fold_in(k_act, 2), coloured.shape)
            noise = jnp.where(ts.iteration >= config.model_warmup, coloured, white)
        (final, _), out = jax.lax.scan(env_step_fn, (state, belief), (step_keys, noise))
        obs = jnp.concatenate([out.pop("obs"), final.obs[None]])
        return Rollout(obs=obs, xi=xi, **out)

    return collect


def finite_episodes(rollout: Rollout) -> jax.Array:
    """(B,) True for the episodes whose states, errors and env info are all finite."""

    def all_finite(x: jax.Array) -> jax.Array:
        return jnp.all(jnp.isfinite(x.reshape(x.shape[0], x.shape[1], -1)), axis=(0, 2))

    r = rollout
    checked = [r.obs, r.eps_pre, r.eps_post] + [x[..., None] for x in jax.tree.leaves(r.info)]
    return functools.reduce(jnp.logical_and, [all_finite(x) for x in checked])


def mask_nonfinite(rollout: Rollout) -> tuple[Rollout, jax.Array]:
    """(rollout with every entry of a non-finite episode zeroed, the (B,) valid mask).

    Zeroing, not only weighting, keeps NaN out of every gradient (0 * NaN = NaN).
    """
    valid = finite_episodes(rollout)

    def zero_invalid(x: jax.Array) -> jax.Array:
        if x.ndim >= 2 and x.shape[1] == valid.shape[0]:
            mask = valid.reshape((1, -1) + (1,) * (x.ndim - 2))
            return jnp.where(mask, x, jnp.zeros_like(x))
        return x

    scrubbed = rollout.replace(**{
        f.name: jax.tree.map(zero_invalid, getattr(rollout, f.name))
        for f in dataclasses.fields(rollout) if f.name != "xi"
    })
    return scrubbed, valid


def make_model_update(
    model: bkf.BKF, config: TrainConfig, optimizer: optax.GradientTransformation, steps_per_epoch: int
) -> Callable[..., tuple[Any, Any, jax.Array]]:
    """``update(nets, opt_state, stats, buffer, iteration, key) -> (nets, opt_state, loss)``:
    Algorithm 1, line 17, ``model_epochs`` passes (``model_warmup_epochs`` in the warm-up)
    of Eq. 6 gradient steps on pairs sampled from the buffer."""
    model_grad = jax.value_and_grad(
        lambda nets, stats, obs, actions, weights, key: bkf.batch_loss(
            model, config.model, bkf.ModelParams(nets=nets, stats=stats), obs, actions, weights, key),
        has_aux=True,
    )
    steps = config.model_epochs * steps_per_epoch
    warmup_epochs = config.model_warmup_epochs

    def update(nets, opt_state, stats, buffer: EpisodeBuffer, iteration: jax.Array, key: jax.Array):
        def grad_step(carry, step_key):
            nets, opt_state = carry
            k_sample, k_loss = jax.random.split(step_key)
            obs, actions, weights = buffer.sample(k_sample, config.model.batch_pairs)
            (_, pred), grads = model_grad(nets, stats, obs, actions, weights, k_loss)
            updates, opt_state = optimizer.update(grads, opt_state, nets)
            return (optax.apply_updates(nets, updates), opt_state), pred

        if warmup_epochs is None or warmup_epochs == config.model_epochs:
            (nets, opt_state), losses = jax.lax.scan(grad_step, (nets, opt_state), jax.random.split(key, steps))
            return nets, opt_state, jnp.mean(losses)
        # A trip count that depends on the iteration: under jax.vmap over seeds (which share
        # the iteration) only the current phase's passes run, where a lax.cond of two scans
        # would run both. The step keys are the scan's (split(key, n)[:m] == split(key, m)).
        warmup_steps = warmup_epochs * steps_per_epoch
        keys = jax.random.split(key, max(steps, warmup_steps))
        num_steps = jnp.where(iteration < config.model_warmup, warmup_steps, steps)

        def body(i, carry):
            params, loss_sum = carry
            params, loss = grad_step(params, keys[i])
            return params, loss_sum + loss

        (nets, opt_state), loss_sum = jax.lax.fori_loop(0, num_steps, body, ((nets, opt_state), jnp.zeros(())))
        return nets, opt_state, loss_sum / num_steps

    return update


def iteration_metrics(
    rollout: Rollout, terms: rewards.RewardTerms, reward: jax.Array, policy_valid: jax.Array,
    model_loss: jax.Array, num_masked: jax.Array,
) -> dict[str, jax.Array]:
    """Per-episode means over the policy's finite episodes (r_cur and eps_pre per step)."""
    steps = rollout.eps_pre.shape[0]
    n_valid = jnp.maximum(jnp.sum(policy_valid), 1)
    per_episode = lambda x: jnp.sum(jnp.sum(x, axis=0) * policy_valid) / n_valid  # noqa: E731
    return dict(
        model_loss=model_loss,
        r_cur=per_episode(rollout.eps_pre - rollout.eps_post) / steps,
        eps_pre=per_episode(rollout.eps_pre) / steps,
        episode_return=per_episode(reward),
        control_cost=per_episode(rollout.control_cost),
        contact_cost=per_episode(rollout.contact_cost),
        nonfinite_episodes=num_masked,
        **terms.cost_shares(jnp.broadcast_to(policy_valid[None], reward.shape)),
    )


def make_train(
    env: Any, config: TrainConfig, buffer_episodes: int | None = None, donate_state: bool = True
) -> tuple[Callable[[jax.Array], TrainState], Callable[[TrainState], tuple[TrainState, dict]]]:
    """Build the jitted ``init_fn(key) -> TrainState`` and ``train_step(ts) -> (ts, metrics)``.

    ``buffer_episodes`` overrides the device-fitted capacity (``buffer_capacity``).
    With ``donate_state`` (the default) train_step donates its input state to XLA, so the
    new state is written into the old one's memory instead of copying the model buffer
    every call; the state passed in is then deleted (write ``ts, m = train_step(ts)``).
    Pass ``donate_state=False`` to call train_step more than once on the same state.
    Under an outer ``jax.jit``/``jax.vmap`` the donation is the outer function's choice.
    """
    model = make_model(env, config)
    method = rewards.method(config.method)
    capacity = buffer_episodes if buffer_episodes is not None else buffer_capacity(env, config)[0]
    transitions = config.num_envs * env.episode_length
    if transitions % config.ppo.minibatches:
        raise ValueError(
            f"num_envs * episode_length = {transitions} must be divisible by "
            f"ppo.minibatches = {config.ppo.minibatches}"
        )
    collect = make_collect(env, config)
    policy_optimizer = ppo.make_optimizer(config.ppo)
    model_optimizer = optax.chain(
        optax.clip_by_global_norm(config.model.max_grad_norm), optax.adam(config.model.learning_rate)
    )
    model_update = make_model_update(
        model, config, model_optimizer, math.ceil(config.num_envs / 2 / config.model.batch_pairs)
    )
    input_size = policy_input_size(env, config)
    half = config.num_envs // 2
    # Both episodes of the first model_random_pairs pairs (see TrainConfig); none by default.
    pair_is_random = np.arange(half) < (config.model_random_pairs if method.learns_policy else 0)
    random_envs = jnp.asarray(np.tile(pair_is_random, 2)) if pair_is_random.any() else None
    last_step = (jnp.arange(env.episode_length) == env.episode_length - 1)[:, None]

    def init_fn(key: jax.Array) -> TrainState:
        k_policy, k_model, k_rng = jax.random.split(key, 3)
        policy = ppo.init_params(k_policy, config.ppo, input_size, env.action_size)
        model_params = model.init_params(k_model)
        return TrainState(
            policy=policy,
            policy_opt=policy_optimizer.init(policy),
            model=model_params,
            model_opt=model_optimizer.init(model_params.nets),
            obs_stats=RunningStats.create(env.obs_size),
            return_stats=RunningStats.create(),
            buffer=EpisodeBuffer.create(capacity // 2, env.episode_length, env.obs_size, env.action_size),
            rng=k_rng,
            iteration=jnp.zeros((), jnp.int32),
            nonfinite_episodes=jnp.zeros((), jnp.int32),
        )

    def reward_terms(r: Rollout) -> rewards.RewardTerms:
        return method.reward_terms(
            r.eps_pre, r.eps_post, r.task_reward, r.control_cost, r.contact_cost,
            config.curiosity_lambda, config.control_cost_coef, config.contact_cost_coef,
        )

    def policy_update(ts: TrainState, r: Rollout, reward: jax.Array, valid: jax.Array, key: jax.Array):
        """PPO on this iteration's episodes; nothing of the policy learns in the model-only
        warm-up (not the value net, nor the return statistics), so the warm-up is the same
        for every method. Under jax.vmap the cond is a select that computes both branches."""
        learner = (ts.policy, ts.policy_opt, ts.return_stats)
        if not method.learns_policy:
            return learner, {}
        trajectories = ppo.Trajectories(
            inputs=r.policy_inputs, actions=r.unit_actions, log_probs=r.log_probs, rewards=reward,
            terminal=r.done | last_step,
            weights=jnp.broadcast_to(valid[None].astype(jnp.float32), reward.shape),
        )

        def learn(learner):
            clip = config.clip_at(ts.iteration)
            entropy_scale = clip / config.ppo.clip if config.ppo.clip > 0 else 1.0
            *learner, info = ppo.learn(*learner, trajectories, key, config.ppo, policy_optimizer, clip,
                                       entropy_scale, config.reward_normalization)
            return tuple(learner), {**info, "clip": clip}

        def frozen(learner):
            return learner, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(learn, learner)[1])

        return jax.lax.cond(ts.iteration >= config.model_warmup, learn, frozen, learner)

    def train_step(ts: TrainState) -> tuple[TrainState, dict]:
        rng, k_xi, k_collect, k_policy, k_model = jax.random.split(ts.rng, 5)
        # Line 4: one xi per pair of episodes (env i and i + num_envs/2: the model's
        # context and target episodes).
        xi = jnp.tile(jax.vmap(env.sample_domain)(jax.random.split(k_xi, half)), (2, 1))
        # Lines 5-15: reset, then step with pre/post-update errors and belief updates.
        rollout, valid = mask_nonfinite(collect(ts, k_collect, xi, random_envs))
        policy_valid = valid if random_envs is None else valid & ~random_envs  # the policy's own episodes
        terms = reward_terms(rollout)  # line 13: r = lambda r_cur - costs
        reward = jnp.where(valid[None], terms.total, 0.0)
        (policy, policy_opt, return_stats), ppo_info = policy_update(ts, rollout, reward, policy_valid, k_policy)  # 16
        # Line 17: the episodes join the model's statistics and buffer, then the model trains.
        episodes_obs, episodes_actions = jnp.swapaxes(rollout.obs, 0, 1), jnp.swapaxes(rollout.actions, 0, 1)
        model_params = model.update_stats(ts.model, episodes_obs, episodes_actions, valid)
        as_pairs = lambda x: jnp.swapaxes(x.reshape((2, -1) + x.shape[1:]), 0, 1)  # noqa: E731
        buffer = ts.buffer.push(as_pairs(episodes_obs), as_pairs(episodes_actions), valid[:half] & valid[half:])
        nets, model_opt, model_loss = model_update(
            model_params.nets, ts.model_opt, model_params.stats, buffer, ts.iteration, k_model
        )
        num_masked = config.num_envs - jnp.sum(valid).astype(jnp.int32)
        new_ts = TrainState(
            policy=policy, policy_opt=policy_opt, model=model_params.replace(nets=nets), model_opt=model_opt,
            obs_stats=ts.obs_stats.merge(rollout.obs[:-1], jnp.broadcast_to(policy_valid[None], reward.shape)),
            return_stats=return_stats, buffer=buffer, rng=rng, iteration=ts.iteration + 1,
            nonfinite_episodes=ts.nonfinite_episodes + num_masked,
        )
        return new_ts, {**ppo_info, **iteration_metrics(rollout, terms, reward, policy_valid, model_loss, num_masked)}

    return jax.jit(init_fn), jax.jit(train_step, donate_argnums=0 if donate_state else ())
