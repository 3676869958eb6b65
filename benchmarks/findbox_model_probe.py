"""Does the BKF pay for finding the box, and not for wandering? Its reward on xi-blind data.

    python -m benchmarks.findbox_model_probe [--size cpu|gpu] [--context pair|causal]
        [--causal-window W] [--prediction mlp|affine] [--target delta|residual]
        [--pairs N] [--steps T] [--updates U] [--seed S] [--json OUT.json]

Collects episode pairs of one xi each with four collectors whose actions never depend on
xi (random Gaussian actions, random reach, reach into the table, sweeps across the box
range at box height), trains the BKF with the findbox preset's model settings (or the
ones given) on two thirds of the pairs of every collector through the library's own
model update, and scores the held-out third with ``BKF.observe_episode``, as Algorithm 1
does. Each held-out step is one of: the *first* box contact of its episode, a later box
contact, a table contact without box contact, or free motion. The result gives, per
collector and class, the step count and the per-step means of r_cur = eps_pre - eps_post
and eps_pre, and the mean r_cur summed over an episode.

Two figures decide whether a policy paid with this model is paid for finding the box
(``verdict``): r_cur at a first box contact should be a good share of its eps_pre (at
least FIRST_CONTACT_SHARE over all collectors' first contacts), and the r_cur that free
motion earns, or costs, over a training episode (random collector, per free step x the
findbox episode length) should be small against what one first contact earns (under
FREE_AGAINST_CONTACT of the smaller of random reach's and sweep's). A model-quality
probe, not a speed figure.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from benchmarks import common
from domcur_jax import bkf, compilation_cache, xla_cpu
from domcur_jax.buffer import EpisodeBuffer
from domcur_jax.evaluation import arm_collectors, collectors
from domcur_jax.config import make_model
from domcur_jax.train import make_model_optimizer, make_model_update

COLLECTORS = ("random", "random_reach", "table_reach", "sweep")
CLASSES = ("first_contact", "later_contact", "table_contact", "free")
TABLE_FORCE_TOL = 1e-6  # N: a table contact is contact force beyond the box's
TABLE_DEPTH = 0.02  # m below the table top: where the table-reach collector aims
UPDATES_PER_CALL = 50  # model gradient steps per compiled update call
FIRST_CONTACT_SHARE = 0.2  # the first contact's r_cur should be at least this share of its eps_pre
FREE_AGAINST_CONTACT = 0.25  # an episode of free motion should earn under this share of one contact


class Size(NamedTuple):
    pairs: int  # episode pairs per collector
    updates: int  # model gradient steps


SIZES = {"cpu": Size(pairs=24, updates=1500), "gpu": Size(pairs=256, updates=6000)}


def collect_pairs(env, num_pairs: int, key: jax.Array, sigma: float) -> dict[str, dict[str, np.ndarray]]:
    """Per collector: obs (P, 2, T+1, o), actions (P, 2, T, a), box and table force (P, 2, T)."""
    k_xi, *keys = jax.random.split(key, 6)
    xi = jax.vmap(env.sample_domain)(jax.random.split(k_xi, num_pairs))
    both = jnp.concatenate([xi, xi])  # episodes i and i + P share xi, as in train_step
    n = 2 * num_pairs

    def random_actions(k):
        act = lambda _, obs, t, k_step: sigma * jax.random.normal(k_step, (env.action_size,))  # noqa: E731
        obs, actions, info = collectors.make_controller_collect(env, act, n)(k, both, jnp.zeros(n))
        return obs, actions, info

    def reach(targets, k):
        ds, info = arm_collectors.collect_reach(env, targets, both, k, return_info=True)
        return ds.obs, ds.actions, info

    def sweep(k):
        ds, info = arm_collectors.collect_sweep(env, n, k, xi=both, return_info=True)
        return ds.obs, ds.actions, info

    k_reach, k_table = jax.random.split(keys[4])
    table_targets = arm_collectors.reach_targets(env, k_table, n).at[:, 2].set(-TABLE_DEPTH)
    runs = {
        "random": lambda: random_actions(keys[0]),
        "random_reach": lambda: reach(arm_collectors.reach_targets(env, k_reach, n), keys[1]),
        "table_reach": lambda: reach(table_targets, keys[2]),
        "sweep": lambda: sweep(keys[3]),
    }

    def as_pairs(x) -> np.ndarray:  # (2P, ...) -> (P, 2, ...)
        x = np.asarray(x)
        return np.swapaxes(x.reshape((2, num_pairs) + x.shape[1:]), 0, 1)

    out = {}
    for name in COLLECTORS:
        obs, actions, info = runs[name]()
        box = np.asarray(info["box_contact_force"])
        out[name] = {"obs": as_pairs(obs), "actions": as_pairs(actions), "box_force": as_pairs(box),
                     "table_force": as_pairs(np.asarray(info["contact_cost"]) - box)}
    return out


def train_model(env, config, obs: np.ndarray, actions: np.ndarray, updates: int, key: jax.Array):
    """``updates`` Eq. 6 gradient steps of the library's model update on pairs ``obs (P, 2, T+1, o)``."""
    per_call = dataclasses.replace(config, num_envs=2 * config.model.batch_pairs, model_epochs=UPDATES_PER_CALL,
                                   model_warmup_epochs=None, model_warmup=0)
    model = make_model(env, per_call)
    optimizer = make_model_optimizer(per_call)
    update = jax.jit(make_model_update(model, per_call, optimizer))
    k_init, k_train = jax.random.split(key)
    params = model.init_params(k_init)
    params = model.update_stats(params, jnp.asarray(obs.reshape((-1,) + obs.shape[2:])),
                                jnp.asarray(actions.reshape((-1,) + actions.shape[2:])))
    buffer = EpisodeBuffer.create(obs.shape[0], obs.shape[2] - 1, obs.shape[-1], actions.shape[-1])
    buffer = buffer.push(jnp.asarray(obs), jnp.asarray(actions), jnp.ones(obs.shape[0], bool))
    nets, opt_state, losses = params.nets, optimizer.init(params.nets), []
    for call in range(max(1, round(updates / UPDATES_PER_CALL))):
        nets, opt_state, loss = update(nets, opt_state, params.stats, buffer, jnp.int32(0),
                                       jax.random.fold_in(k_train, call))
        losses.append(float(loss))
    print(f"model loss (mean of {UPDATES_PER_CALL} updates): first {losses[0]:.4f}, last {losses[-1]:.4f}")
    return model, params.replace(nets=nets), losses


def step_classes(box_force: np.ndarray, table_force: np.ndarray) -> dict[str, np.ndarray]:
    """(E, T) masks of each step's class: an episode's first box contact, its later box
    contacts, table contacts without the box, free motion."""
    box = box_force > 0
    first = np.zeros_like(box)
    touched = box.any(axis=1)
    first[np.flatnonzero(touched), box.argmax(axis=1)[touched]] = True
    table = (table_force > TABLE_FORCE_TOL) & ~box
    return {"first_contact": first, "later_contact": box & ~first, "table_contact": table,
            "free": ~box & ~table}


def score(model, params, d: dict[str, np.ndarray], held: int) -> dict:
    """The held-out pairs' figures of one collector (see the module docstring)."""
    flat = lambda x: x[:held].reshape((-1,) + x.shape[2:])  # noqa: E731
    pre, post, _ = jax.jit(jax.vmap(lambda o, a: model.observe_episode(params, o, a)))(
        jnp.asarray(flat(d["obs"])), jnp.asarray(flat(d["actions"])))
    pre, r_cur = np.asarray(pre), np.asarray(pre - post)
    classes = step_classes(flat(d["box_force"]), flat(d["table_force"]))
    result = {"episodes": int(pre.shape[0]), "episodes_with_box_contact": int(classes["first_contact"].sum())}
    for name, mask in classes.items():
        steps = int(mask.sum())
        result[name] = {"steps": steps,
                        "r_cur": float(r_cur[mask].mean()) if steps else None,
                        "eps_pre": float(pre[mask].mean()) if steps else None}
    result["episode_r_cur_sum"] = float(r_cur.sum(axis=1).mean())
    return result


def verdict(by_collector: dict, episode_length: int) -> dict:
    """The two figures that say whether the box pays (module docstring), and whether they pass.
    The first-contact share pools every collector's first contacts (few collectors have many);
    the per-collector shares are reported beside it."""
    firsts = [r["first_contact"] for r in by_collector.values() if r["first_contact"]["steps"]]
    pooled = (sum(f["r_cur"] * f["steps"] for f in firsts) / sum(f["eps_pre"] * f["steps"] for f in firsts)
              if firsts else None)
    shares = {name: r["first_contact"]["r_cur"] / r["first_contact"]["eps_pre"]
              for name, r in by_collector.items() if r["first_contact"]["steps"]}
    contact = [by_collector[n]["first_contact"]["r_cur"] for n in ("random_reach", "sweep")
               if by_collector[n]["first_contact"]["steps"]]
    free_episode = by_collector["random"]["free"]["r_cur"] * episode_length
    smallest = min(contact) if contact else None
    return {
        "first_contact_share": pooled, "first_contact_share_by_collector": shares,
        "free_r_cur_per_training_episode": free_episode,
        "smallest_first_contact_r_cur": smallest,
        "first_contact_share_passes": pooled is not None and pooled >= FIRST_CONTACT_SHARE,
        "free_against_contact_passes": smallest is not None and abs(free_episode) < FREE_AGAINST_CONTACT * smallest,
    }


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m benchmarks.findbox_model_probe",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--size", choices=sorted(SIZES), default="cpu",
                   help="cpu: minutes on 2 cores (default); gpu: one device call")
    p.add_argument("--context", choices=bkf.MODEL_CONTEXTS, help="Eq. 6 context (default: the preset's)")
    p.add_argument("--causal-window", type=int, help="with --context causal (default: the preset's)")
    p.add_argument("--prediction", choices=("affine", "mlp"), help="prediction head (default: the preset's)")
    p.add_argument("--target", choices=bkf.MODEL_TARGETS, help="model target (default: the preset's)")
    p.add_argument("--model", type=json.loads, default={}, metavar="JSON",
                   help='other ModelConfig fields, e.g. \'{"latent_size": 8}\'')
    p.add_argument("--pairs", type=int, help="episode pairs per collector (default: the size's)")
    p.add_argument("--steps", type=int, help="steps per episode (default: the env's, 250)")
    p.add_argument("--updates", type=int, help="model gradient steps (default: the size's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grid", action="store_true",
                   help="compare every context (pair, causal window 1) x target x head (or --prediction's) "
                        "on the same data; the JSON is then a list")
    p.add_argument("--json", help="write the result here")
    return p


def grid_models(args) -> list[dict]:
    """The ModelConfig changes --grid compares: (pair, causal window 1) x targets x heads."""
    heads = [args.prediction] if args.prediction else ["mlp", "affine"]
    contexts = [{"context": "pair", "causal_window": None}, {"context": "causal", "causal_window": 1}]
    return [{**args.model, **c, "target": t, "prediction": h} for h in heads for c in contexts for t in bkf.MODEL_TARGETS]


def main(argv: list[str] | None = None) -> dict:
    parser = build_parser()
    args = parser.parse_args(argv)
    size = SIZES[args.size]
    pairs, updates = args.pairs or size.pairs, args.updates or size.updates
    if pairs < 3 or updates < 1 or (args.steps is not None and args.steps < 1):
        parser.error("need --pairs >= 3, --updates >= 1 and --steps >= 1")
    xla_cpu.use_mjx_flags()
    compilation_cache.enable()
    import envs
    from experiments.configs import presets

    started, meta = time.time(), common.metadata()  # the code as it was when the run started
    preset = presets.get("findbox", args.size)
    changes = {**args.model, **{k: v for k, v in (("context", args.context), ("causal_window", args.causal_window),
                                                  ("prediction", args.prediction), ("target", args.target))
                                if v is not None}}
    if args.context == "pair":
        changes.setdefault("causal_window", None)
    training_length = envs.make("findbox").episode_length
    env = envs.make("findbox", **{**preset.env_overrides, "episode_length": args.steps or training_length})
    k_data, k_model = jax.random.split(jax.random.PRNGKey(args.seed))
    data = collect_pairs(env, pairs, k_data, preset.train.random_action_std)
    collected = time.time() - started
    print(f"collected {len(data) * 2 * pairs} episodes of {env.episode_length} steps in {collected:.0f} s")
    held = pairs // 3
    train = {k: np.concatenate([d[k][held:] for d in data.values()]) for k in ("obs", "actions")}
    results = []
    for model_changes in grid_models(args) if args.grid else [changes]:
        trained = time.time()
        config = dataclasses.replace(preset.train, model=dataclasses.replace(preset.train.model, **model_changes))
        model, params, losses = train_model(env, config, train["obs"], train["actions"], updates, k_model)
        by_collector = {name: score(model, params, d, held) for name, d in data.items()}
        result = {
            "model": dataclasses.asdict(config.model), "episode_length": env.episode_length,
            "training_episode_length": training_length, "pairs_per_collector": pairs, "held_out_pairs": held,
            "updates": updates, "seed": args.seed, "size": args.size,
            "model_loss_first_last": [losses[0], losses[-1]],
            "by_collector": by_collector, "verdict": verdict(by_collector, training_length),
            "collect_seconds": round(collected, 1), "train_seconds": round(time.time() - trained, 1),
            **meta, "device": meta["card"],
        }
        print_table(result)
        results.append(result)
        if args.json:  # after every model, so a stopped grid keeps what it measured
            common.write_json(args.json, results if args.grid else result)
    return results if args.grid else results[0]


def print_table(result: dict) -> None:
    m = result["model"]
    print(f"model: context {m['context']} (window {m['causal_window']}), head {m['prediction']}, "
          f"target {m['target']}; r_cur / eps_pre per step, held-out episodes")
    print(f"{'collector':<13}" + "".join(f"{c:>24}" for c in CLASSES) + f"{'r_cur/episode':>15}")
    for name, r in result["by_collector"].items():
        cells = [f"{r[c]['r_cur']:.4g} / {r[c]['eps_pre']:.3g} ({r[c]['steps']})" if r[c]["steps"] else "-"
                 for c in CLASSES]
        print(f"{name:<13}" + "".join(f"{c:>24}" for c in cells) + f"{r['episode_r_cur_sum']:>15.4g}")
    v = result["verdict"]
    shares = ", ".join(f"{k} {s:.0%}" for k, s in v["first_contact_share_by_collector"].items())
    pooled = "-" if v["first_contact_share"] is None else f"{v['first_contact_share']:.0%}"
    print(f"first contact r_cur / eps_pre: {pooled} over all ({shares}; >= {FIRST_CONTACT_SHARE:.0%}: "
          f"{v['first_contact_share_passes']}); free motion per training episode "
          f"{v['free_r_cur_per_training_episode']:.4g} vs smallest first contact "
          f"{v['smallest_first_contact_r_cur']} (< {FREE_AGAINST_CONTACT}x: {v['free_against_contact_passes']})")


if __name__ == "__main__":
    main()
