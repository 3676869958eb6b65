"""Can the BKF express the hidden box? Its reward on scripted findbox data, by transition class.

    python benchmarks/findbox_model_probe.py [--prediction affine|mlp] [--context pair]
        [--pairs 32] [--steps 100] [--updates 1500] [--seed 0] [--json OUT.json]

Collects episode pairs of one xi each with four scripted collectors (random Gaussian
actions, random reach, reach into the table, reach into the box), trains the BKF on two thirds of the pairs with
the findbox preset's model settings (the head and the loss context can be changed), and
scores the held-out third with ``BKF.observe`` as Algorithm 1 does: per step eps_pre and
r_cur = eps_pre - eps_post, averaged over three transition classes (robot-box contact,
robot-table contact without box contact, free motion), with the mean contact force
(contact_cost, N) of each class. ``xi_readout_r2`` is the R^2 of a
linear regression from the final belief (mu, log P) of box-reach episodes to xi, fitted
on half of them and scored on the other half. A model quality probe, not a speed figure.
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import subprocess
import time

import jax
import jax.numpy as jnp
import numpy as np
import optax

import envs
from domcur_jax import bkf, compilation_cache
from domcur_jax.evaluation import collectors
from experiments.configs import presets

TABLE_FORCE_TOL = 1e-6  # N; table contact = contact force beyond the box's
TABLE_DEPTH = 0.02  # m below the table top: where the table-reach collector aims


def collect_pairs(env, num_pairs: int, key: jax.Array, sigma: float) -> dict[str, dict[str, np.ndarray]]:
    """Per collector: obs (P, 2, T+1, o), actions (P, 2, T, a), xi (P, 2), box and table force (P, 2, T)."""
    k_xi, k_random, k_reach, k_box, k_targets = jax.random.split(key, 5)
    xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_pairs))
    both = jnp.concatenate([xi, xi])  # episode i and i + P share xi, as in train_step

    random_act = lambda _, obs, t, k: sigma * jax.random.normal(k, (env.action_size,))  # noqa: E731
    run_random = collectors.make_controller_collect(env, random_act, 2 * num_pairs)
    obs, actions, info = run_random(k_random, both, jnp.zeros(2 * num_pairs))
    data = {"random": (obs, actions, both, info)}
    k_targets, k_table, k_table_run = jax.random.split(k_targets, 3)
    reach_targets = collectors.reach_targets(env, k_targets, 2 * num_pairs)
    # Table reach: random reach targets TABLE_DEPTH under the table top, so the hand presses on it.
    table_targets = collectors.reach_targets(env, k_table, 2 * num_pairs).at[:, 2].set(-TABLE_DEPTH)
    for name, targets, k in (("random_reach", reach_targets, k_reach),
                             ("table_reach", table_targets, k_table_run),
                             ("box_reach", collectors.box_reach_targets(env, both), k_box)):
        ds, info = collectors.collect_reach(env, targets, both, k, return_info=True)
        data[name] = (ds.obs, ds.actions, ds.xi, info)

    def as_pairs(x) -> np.ndarray:  # (2P, ...) -> (P, 2, ...)
        x = np.asarray(x)
        return np.swapaxes(x.reshape((2, num_pairs) + x.shape[1:]), 0, 1)

    out = {}
    for name, (obs, actions, xi_, info) in data.items():
        box = np.asarray(info["box_contact_force"])
        out[name] = {"obs": as_pairs(obs), "actions": as_pairs(actions), "xi": as_pairs(xi_),
                     "box_force": as_pairs(box), "table_force": as_pairs(np.asarray(info["contact_cost"]) - box)}
    return out


def train_model(model: bkf.BKF, config: bkf.ModelConfig, obs: np.ndarray, actions: np.ndarray,
                updates: int, key: jax.Array) -> bkf.ModelParams:
    """``updates`` Adam steps of ``bkf.batch_loss`` on batches of ``config.batch_pairs`` pairs."""
    k_init, k_train = jax.random.split(key)
    params = model.init_params(k_init)
    flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
    params = model.update_stats(params, jnp.asarray(flat(obs)), jnp.asarray(flat(actions)))
    optimizer = optax.chain(optax.clip_by_global_norm(config.max_grad_norm), optax.adam(config.learning_rate))
    obs, actions = jnp.asarray(obs), jnp.asarray(actions)
    weights = jnp.ones(config.batch_pairs)

    def loss(nets, k):
        k_batch, k_loss = jax.random.split(k)
        idx = jax.random.randint(k_batch, (config.batch_pairs,), 0, obs.shape[0])
        return bkf.batch_loss(model, config, params.replace(nets=nets), obs[idx], actions[idx], weights, k_loss)

    @jax.jit
    def run(nets):
        def step(carry, k):
            nets, opt = carry
            (_, pred), grads = jax.value_and_grad(loss, has_aux=True)(nets, k)
            upd, opt = optimizer.update(grads, opt, nets)
            return (optax.apply_updates(nets, upd), opt), pred

        (nets, _), preds = jax.lax.scan(step, (nets, optimizer.init(nets)), jax.random.split(k_train, updates))
        return nets, preds

    nets, preds = run(params.nets)
    print(f"model loss: first 50 updates {float(jnp.mean(preds[:50])):.3f}, last 50 {float(jnp.mean(preds[-50:])):.3f}")
    return params.replace(nets=nets)


def filter_episodes(model: bkf.BKF, params: bkf.ModelParams, obs: np.ndarray, actions: np.ndarray):
    """eps_pre, eps_post (E, T) and the final belief of each episode, as Algorithm 1 computes them."""

    def episode(o, a):
        def step(belief, x):
            pre, post, belief = model.observe(params, belief, *x)
            return belief, (pre, post)

        final, (pre, post) = jax.lax.scan(step, model.prior(params), (o[:-1], a, o[1:]))
        return pre, post, final

    return jax.jit(jax.vmap(episode))(jnp.asarray(obs), jnp.asarray(actions))


def readout_r2(features: np.ndarray, xi: np.ndarray) -> float:
    """R^2 on the second half of a least-squares linear readout fitted on the first half."""
    half = features.shape[0] // 2
    design = np.concatenate([features, np.ones((features.shape[0], 1))], axis=1)
    coef, *_ = np.linalg.lstsq(design[:half], xi[:half], rcond=None)
    residual = xi[half:] - design[half:] @ coef
    return float(1.0 - np.sum(residual**2) / np.sum((xi[half:] - xi[half:].mean(axis=0)) ** 2))


def code_version() -> str:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--prediction", default=None, help="prediction head (default: the preset's)")
    p.add_argument("--context", default=None, help="Eq. 6 context (default: the preset's)")
    p.add_argument("--causal-window", type=int, default=None, help="with --context causal")
    p.add_argument("--pairs", type=int, default=32, help="episode pairs per collector (default 32)")
    p.add_argument("--steps", type=int, default=100,
                   help="steps per episode (default 100: a reach settles within 50, contact-rich MJX steps are slow)")
    p.add_argument("--updates", type=int, default=1500, help="model gradient steps (default 1500)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", help="write the result here")
    args = p.parse_args(argv)
    compilation_cache.enable()
    t0 = time.time()
    preset = presets.get("findbox", "cpu")
    changes = {k: v for k, v in (("prediction", args.prediction), ("context", args.context),
                                 ("causal_window", args.causal_window)) if v is not None}
    config = dataclasses.replace(preset.train.model, **changes)
    env = envs.make("findbox", **{**preset.env_overrides, "episode_length": args.steps})
    model = bkf.BKF.from_config(env.obs_size, env.action_size, config)
    k_data, k_model = jax.random.split(jax.random.PRNGKey(args.seed))
    data = collect_pairs(env, args.pairs, k_data, preset.train.random_action_std)
    print(f"collected {len(data) * 2 * args.pairs} episodes in {time.time() - t0:.0f} s")
    held = args.pairs // 3
    train = {k: np.concatenate([d[k][held:] for d in data.values()]) for k in ("obs", "actions")}
    params = train_model(model, config, train["obs"], train["actions"], args.updates, k_model)

    totals = {c: {"r_cur": 0.0, "eps_pre": 0.0, "force": 0.0, "steps": 0}
              for c in ("box_contact", "table_contact", "free")}
    r2 = None
    for name, d in data.items():
        flat = lambda x: x.reshape((-1,) + x.shape[2:])  # noqa: E731
        box, table = flat(d["box_force"][:held]) > 0, flat(d["table_force"][:held]) > TABLE_FORCE_TOL
        pre, post, _ = filter_episodes(model, params, flat(d["obs"][:held]), flat(d["actions"][:held]))
        pre, r_cur = np.asarray(pre), np.asarray(pre - post)
        force = flat(d["box_force"][:held]) + flat(d["table_force"][:held])
        for cls, mask in (("box_contact", box), ("table_contact", table & ~box), ("free", ~box & ~table)):
            totals[cls]["r_cur"] += float(r_cur[mask].sum())
            totals[cls]["eps_pre"] += float(pre[mask].sum())
            totals[cls]["force"] += float(force[mask].sum())
            totals[cls]["steps"] += int(mask.sum())
        if name == "box_reach":  # every box-reach episode, held out or not, for the readout
            _, _, final = filter_episodes(model, params, flat(d["obs"]), flat(d["actions"]))
            features = np.concatenate([np.asarray(final.mean), np.log(np.asarray(final.var))], axis=1)
            r2 = readout_r2(features, flat(d["xi"]))
    per_step = lambda key: {c: t[key] / max(t["steps"], 1) for c, t in totals.items()}  # noqa: E731
    result = {
        "model": dataclasses.asdict(config),
        "updates": args.updates, "pairs_per_collector": args.pairs, "steps_per_episode": args.steps, "held_out_pairs": held, "seed": args.seed,
        "r_cur_per_step": per_step("r_cur"),
        "eps_pre_per_step": per_step("eps_pre"),
        "contact_force_per_step_n": per_step("force"),
        "steps": {c: t["steps"] for c, t in totals.items()},
        "xi_readout_r2": r2,
        "seconds": round(time.time() - t0, 1),
        "date": datetime.date.today().isoformat(), "code": code_version(),
        "device": jax.devices()[0].device_kind, "jax": jax.__version__,
    }
    r = result["r_cur_per_step"]
    print(json.dumps({k: result[k] for k in ("r_cur_per_step", "eps_pre_per_step", "contact_force_per_step_n",
                                             "steps", "xi_readout_r2")}))
    print(f"box-contact r_cur / table {r['box_contact'] / max(abs(r['table_contact']), 1e-12):.1f}x, "
          f"/ free {r['box_contact'] / max(abs(r['free']), 1e-12):.1f}x")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)
    return result


if __name__ == "__main__":
    main()
