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
ceil(num_envs / 2 / model.batch_pairs) gradient steps (at most model.max_steps_per_pass,
with a larger batch beyond it: ``config.model_schedule``), i.e. as many episodes as were
just collected; xi is sampled once per *pair* of episodes (env i and env i + num_envs/2),
so that the model can be trained with context and targets from different episodes of
the same xi (``domcur_jax.bkf``); each episode's xi is still a draw from p(xi); the
non-learned ``random`` collector still trains the model (so its model loss can be
compared) but has no policy update; ``task`` is PPO on the environment's own reward minus
the control/contact cost (the paper's task-policy baseline, e.g. FetchSlide), with the
model trained alongside on its data. The policy samples u unbounded (PPO's log-probs use
it); the env gets, the model is scored on and the buffer keeps a = action_limit *
clip(u, -1, 1), the action that was applied.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from domcur_jax import bkf, model_loss, ppo, rewards
from domcur_jax.buffer import EpisodeBuffer, device_memory_bytes, episode_bytes, fit_capacity
from domcur_jax.collect import Rollout, make_collect, mask_nonfinite
from domcur_jax.config import TrainConfig, make_model, model_schedule, policy_input_size
from domcur_jax.normalizer import RunningStats
from domcur_jax.sharding import Layout, num_envs_error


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


@dataclasses.dataclass(frozen=True)
class Trainer:
    """What ``train_step`` uses besides the state, built once by ``make_train``."""

    env: Any
    config: TrainConfig
    method: rewards.Method
    model: bkf.BKF
    collect: Callable[..., Rollout]
    policy_optimizer: optax.GradientTransformation
    model_optimizer: optax.GradientTransformation
    model_update: Callable[..., tuple[Any, Any, jax.Array]]  # make_model_update's
    layout: Layout
    capacity: int  # episodes the model buffer holds
    random_envs: jax.Array | None  # (num_envs,) the model_random_fraction episodes; None: none
    last_step: jax.Array  # (T, 1) True at each episode's last step, terminal for GAE

    @property
    def half(self) -> int:
        return self.config.num_envs // 2


def make_train(
    env: Any, config: TrainConfig, buffer_episodes: int | None = None, donate_state: bool = True,
    mesh: jax.sharding.Mesh | None = None,
) -> tuple[Callable[[jax.Array], TrainState], Callable[[TrainState], tuple[TrainState, dict]]]:
    """Build the jitted ``init_fn(key) -> TrainState`` and ``train_step(ts) -> (ts, metrics)``.

    ``buffer_episodes`` overrides the device-fitted capacity (``buffer_capacity``).
    ``mesh`` (axis "envs", ``domcur_jax.sharding.make_mesh``) splits the episodes, the
    learning batches and the model buffer over its devices; the result is the
    single-device one up to float summation order (docs/architecture.md, "Several devices").
    With ``donate_state`` (the default) train_step donates its input state to XLA, so the
    new state is written into the old one's memory instead of copying the model buffer
    every call; the state passed in is then deleted (write ``ts, m = train_step(ts)``).
    Pass ``donate_state=False`` to call train_step more than once on the same state.
    Under an outer ``jax.jit``/``jax.vmap`` the donation is the outer function's choice.
    """
    trainer = make_trainer(env, config, buffer_episodes, Layout(mesh))
    return (jax.jit(functools.partial(init_state, trainer)),
            jax.jit(functools.partial(train_step, trainer), donate_argnums=0 if donate_state else ()))


def train_step(t: Trainer, ts: TrainState) -> tuple[TrainState, dict]:
    """One iteration of Algorithm 1 for ``num_envs`` episodes (the module's docstring)."""
    config, env = t.config, t.env
    rng, k_xi, k_collect, k_policy, k_model = jax.random.split(ts.rng, 5)
    # Line 4: one xi per pair of episodes (env i and i + num_envs/2: the model's
    # context and target episodes).
    xi = jnp.tile(jax.vmap(env.sample_domain)(jax.random.split(k_xi, t.half)), (2, 1))
    # Lines 5-15: reset, then step with pre/post-update errors and belief updates.
    rollout, valid = mask_nonfinite(t.collect(ts, k_collect, xi, t.random_envs))
    policy_valid = valid if t.random_envs is None else valid & ~t.random_envs  # the policy's own episodes
    terms = reward_terms(t.method, rollout, config.reward_weights)  # line 13: r = lambda r_cur - costs
    reward = jnp.where(valid[None], terms.total, 0.0)
    (policy, policy_opt, return_stats), ppo_info = policy_update(t, ts, rollout, reward, policy_valid, k_policy)  # 16
    # Line 17: the episodes join the model's statistics and buffer, then the model trains.
    model_params, buffer = remember_episodes(t, ts, rollout, valid)
    nets, model_opt, model_loss = t.model_update(
        model_params.nets, ts.model_opt, model_params.stats, buffer, ts.iteration, k_model
    )
    num_masked = config.num_envs - jnp.sum(valid).astype(jnp.int32)
    new_ts = TrainState(
        policy=policy, policy_opt=policy_opt, model=model_params.replace(nets=nets), model_opt=model_opt,
        obs_stats=ts.obs_stats.merge(rollout.obs[:-1], jnp.broadcast_to(policy_valid[None], reward.shape)),
        return_stats=return_stats, buffer=buffer, rng=rng, iteration=ts.iteration + 1,
        nonfinite_episodes=ts.nonfinite_episodes + num_masked,
    )
    metrics = iteration_metrics(rollout, terms, reward, policy_valid, model_loss, num_masked)
    return t.layout.state(new_ts), {**ppo_info, **metrics}


def make_trainer(env: Any, config: TrainConfig, buffer_episodes: int | None, layout: Layout) -> Trainer:
    """The parts of ``train_step``, after checking that ``config`` fits ``env`` and the devices."""
    devices = layout.num_devices
    capacity = buffer_episodes if buffer_episodes is not None else buffer_capacity(env, config, devices)[0]
    if error := num_envs_error(config.num_envs, devices):
        raise ValueError(error)
    if (capacity // 2) % devices:
        raise ValueError(f"the model buffer's {capacity // 2} episode pairs do not split evenly over {devices} devices")
    transitions = config.num_envs * env.episode_length
    if transitions % config.ppo.minibatches:
        raise ValueError(
            f"num_envs * episode_length = {transitions} must be divisible by "
            f"ppo.minibatches = {config.ppo.minibatches}"
        )
    model = make_model(env, config)
    method = rewards.method(config.method)
    model_optimizer = make_model_optimizer(config)
    # Both episodes of the first model_random_pairs pairs (see TrainConfig); none by default.
    pair_is_random = np.arange(config.num_envs // 2) < (config.model_random_pairs if method.learns_policy else 0)
    return Trainer(
        env=env, config=config, method=method, model=model, collect=make_collect(env, config, layout=layout),
        policy_optimizer=ppo.make_optimizer(config.ppo), model_optimizer=model_optimizer,
        model_update=make_model_update(model, config, model_optimizer, layout), layout=layout, capacity=capacity,
        random_envs=jnp.asarray(np.tile(pair_is_random, 2)) if pair_is_random.any() else None,
        last_step=(jnp.arange(env.episode_length) == env.episode_length - 1)[:, None],
    )


def init_state(t: Trainer, key: jax.Array) -> TrainState:
    """A fresh run: new policy, value and model nets, empty statistics and buffer."""
    env, config = t.env, t.config
    k_policy, k_model, k_rng = jax.random.split(key, 3)
    policy = ppo.init_params(k_policy, config.ppo, policy_input_size(env, config), env.action_size)
    model_params = t.model.init_params(k_model)
    return t.layout.state(TrainState(
        policy=policy,
        policy_opt=t.policy_optimizer.init(policy),
        model=model_params,
        model_opt=t.model_optimizer.init(model_params.nets),
        obs_stats=RunningStats.create(env.obs_size),
        return_stats=RunningStats.create(),
        buffer=EpisodeBuffer.create(t.capacity // 2, env.episode_length, env.obs_size, env.action_size),
        rng=k_rng,
        iteration=jnp.zeros((), jnp.int32),
        nonfinite_episodes=jnp.zeros((), jnp.int32),
    ))


def reward_terms(method: rewards.Method, r: Rollout, weights: rewards.RewardWeights) -> rewards.RewardTerms:
    """Line 13: each step's reward of ``method`` (Eqs. 4-5), split into signal and costs."""
    return method.reward_terms(r.eps_pre, r.eps_post, r.task_reward, r.control_cost, r.contact_cost, weights)


def policy_update(t: Trainer, ts: TrainState, r: Rollout, reward: jax.Array, valid: jax.Array, key: jax.Array):
    """Line 16: PPO on this iteration's episodes -> ((policy, policy_opt, return_stats), info).
    Nothing of the policy learns in the model-only warm-up (not the value net, nor the
    return statistics), so the warm-up is the same for every method. Under jax.vmap the
    cond is a select that computes both branches."""
    config = t.config
    learner = (ts.policy, ts.policy_opt, ts.return_stats)
    if not t.method.learns_policy:
        return learner, {}
    trajectories = ppo.Trajectories(
        inputs=r.policy_inputs, actions=r.unit_actions, log_probs=r.log_probs, rewards=reward,
        terminal=r.done | t.last_step,
        weights=jnp.broadcast_to(valid[None].astype(jnp.float32), reward.shape),
    )

    def learn(learner):
        clip = config.clip_at(ts.iteration)
        entropy_scale = clip / config.ppo.clip if config.ppo.clip > 0 else 1.0
        *learner, info = ppo.learn(*learner, trajectories, key, config.ppo, t.policy_optimizer, clip,
                                   entropy_scale, config.reward_normalization, t.layout.split)
        return tuple(learner), {**info, "clip": clip}

    def frozen(learner):
        return learner, jax.tree.map(lambda s: jnp.zeros(s.shape, s.dtype), jax.eval_shape(learn, learner)[1])

    return jax.lax.cond(ts.iteration >= config.model_warmup, learn, frozen, learner)


def remember_episodes(t: Trainer, ts: TrainState, r: Rollout, valid: jax.Array) -> tuple[bkf.ModelParams, EpisodeBuffer]:
    """The finite episodes join the model's input statistics, and their pairs (both
    episodes finite) the replay buffer."""
    episodes_obs, episodes_actions = jnp.swapaxes(r.obs, 0, 1), jnp.swapaxes(r.actions, 0, 1)
    model_params = t.model.update_stats(ts.model, episodes_obs, episodes_actions, valid)
    as_pairs = lambda x: jnp.swapaxes(x.reshape((2, -1) + x.shape[1:]), 0, 1)  # noqa: E731
    buffer = ts.buffer.push(as_pairs(episodes_obs), as_pairs(episodes_actions), valid[:t.half] & valid[t.half:])
    return model_params, buffer


def buffer_capacity(env: Any, config: TrainConfig, num_devices: int = 1) -> tuple[int, str | None]:
    """Episodes the model buffer holds on ``num_devices`` devices (each keeps its share of the
    pairs), and a message if sized down."""
    per_episode = episode_bytes(env.episode_length, env.obs_size, env.action_size)
    memory = device_memory_bytes()
    total = None if memory is None else memory * num_devices
    capacity, message = fit_capacity(config.buffer_episodes, per_episode, total)
    if (capacity // 2) % num_devices:  # each device holds the same number of pairs
        whole = 2 * (capacity // 2 - (capacity // 2) % num_devices)
        message = (f"{message}; " if message else "") + (
            f"model buffer: {whole} episodes, not {capacity}, so that its pairs split evenly over "
            f"{num_devices} devices")
        capacity = whole
    if capacity < config.num_envs:
        raise ValueError(
            f"the model buffer fits only {capacity} episodes on {num_devices} device(s), fewer than "
            f"num_envs={config.num_envs}; lower num_envs"
        )
    return capacity, message


def make_model_optimizer(config: TrainConfig) -> optax.GradientTransformation:
    """Adam on the model's nets with global-norm clipping, at the schedule's learning rate."""
    return optax.chain(optax.clip_by_global_norm(config.model.max_grad_norm),
                       optax.adam(model_schedule(config).learning_rate))


def make_model_update(
    model: bkf.BKF, config: TrainConfig, optimizer: optax.GradientTransformation, layout: Layout = Layout()
) -> Callable[..., tuple[Any, Any, jax.Array]]:
    """``update(nets, opt_state, stats, buffer, iteration, key) -> (nets, opt_state, loss)``:
    Algorithm 1, line 17, ``model_epochs`` passes (``model_warmup_epochs`` in the warm-up)
    of Eq. 6 gradient steps on pairs sampled from the buffer (each batch split by ``layout``)."""
    schedule = model_schedule(config)
    model_grad = jax.value_and_grad(
        lambda nets, stats, obs, actions, weights, key: model_loss.batch_loss(
            model, config.model, bkf.ModelParams(nets=nets, stats=stats), obs, actions, weights, key),
        has_aux=True,
    )
    steps_per_epoch = schedule.steps_per_pass
    steps = config.model_epochs * steps_per_epoch
    warmup_epochs = config.model_warmup_epochs

    def update(nets, opt_state, stats, buffer: EpisodeBuffer, iteration: jax.Array, key: jax.Array):
        def grad_step(carry, step_key):
            nets, opt_state = carry
            k_sample, k_loss = jax.random.split(step_key)
            obs, actions, weights = layout.split(buffer.sample(k_sample, schedule.batch_pairs))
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
