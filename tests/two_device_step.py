"""Two train_steps of one small spots config, on one device and on a 2-device mesh, for
tests/test_sharding.py (which runs this with two CPU devices: XLA_FLAGS must be set
before JAX starts, and the rest of the suite runs on one).

    XLA_FLAGS=--xla_force_host_platform_device_count=2 python tests/two_device_step.py OUT.npz

OUT.npz holds every state leaf and metric after each step, both runs ("one/...", "two/...");
OUT.json where the 2-device run put its data and how much it all-reduced.
"""
import json
import math
import re
import sys
from pathlib import Path

import jax
import numpy as np

import envs
from domcur_jax import compilation_cache
from domcur_jax.bkf import ModelConfig
from domcur_jax.ppo import PPOConfig
from domcur_jax.sharding import AXIS, Layout, make_mesh
from domcur_jax.collect import make_collect
from domcur_jax.config import TrainConfig
from domcur_jax.train import make_train

STEPS = 2
ENV = envs.make("spots", episode_length=20)
# PPO from the first step (model_warmup=0) and the pair loss, whose belief/target sampling
# and the xi pairing (env i with i + num_envs/2) cross the devices' halves of the episodes.
CONFIG = TrainConfig(
    num_envs=16, model_warmup=0, clip_ramp=2, model_epochs=2, buffer_episodes=64, policy_input="state_belief",
    ppo=PPOConfig(minibatches=4, epochs=2, noise_exponent=1.0),
    model=ModelConfig(hidden=(16, 16), latent_size=4, context="pair", batch_pairs=4, num_beliefs=8, num_targets=8),
)


def all_reduced_floats(compiled_text: str) -> int:
    """f32 elements summed over devices by the program's all-reduces (each op counted once)."""
    total = 0
    for line in compiled_text.splitlines():
        match = re.match(r"\s*(?:ROOT )?%\S+ = (.*?) all-reduce(?:-start)?\(", line)
        if match:
            total += sum(math.prod(int(d) for d in dims.split(",") if d)
                         for dims in re.findall(r"f32\[([0-9,]*)\]", match.group(1)))
    return total


def size(tree) -> int:
    return sum(x.size for x in jax.tree.leaves(tree))


def main(out: Path) -> None:
    assert jax.device_count() == 2, f"needs 2 devices, found {jax.device_count()} (set XLA_FLAGS)"
    compilation_cache.enable()
    mesh = make_mesh(2)
    arrays, facts = {}, {}
    for name, run_mesh in (("one", None), ("two", mesh)):
        init_fn, train_step = make_train(ENV, CONFIG, mesh=run_mesh, donate_state=False)
        ts = init_fn(jax.random.PRNGKey(3))
        if run_mesh is not None:
            text = train_step.lower(ts).compile().as_text()
            facts["all_reduced_floats"] = all_reduced_floats(text)
            facts["gradient_floats"] = size(ts.policy) + size(ts.model.nets)
        for step in range(1, STEPS + 1):
            ts, metrics = train_step(ts)
            for path, leaf in jax.tree_util.tree_leaves_with_path(ts):
                arrays[f"{name}/{step}/state{jax.tree_util.keystr(path)}"] = np.asarray(leaf)
            for key, value in metrics.items():
                arrays[f"{name}/{step}/metrics/{key}"] = np.asarray(value)
        if run_mesh is not None:
            buffer = ts.buffer.obs
            facts["buffer_devices"] = len(buffer.sharding.device_set)
            facts["buffer_spec"] = list(getattr(buffer.sharding, "spec", ()))  # none: not on a mesh
            facts["buffer_shard_pairs"] = sorted(s.data.shape[0] for s in buffer.addressable_shards)
            facts["buffer_pairs"] = buffer.shape[0]
            facts["policy_replicated"] = ts.policy.log_std.sharding.is_fully_replicated
    # The episodes of a rollout, split by the layout; and a vmapped seed axis stays whole.
    init_fn, _ = make_train(ENV, CONFIG, mesh=mesh)
    collect = jax.jit(make_collect(ENV, CONFIG, layout=Layout(mesh)))
    rollout = collect(init_fn(jax.random.PRNGKey(0)), jax.random.PRNGKey(1))
    facts["rollout_shard_episodes"] = sorted(s.data.shape[1] for s in rollout.obs.addressable_shards)
    seeds = jax.jit(jax.vmap(init_fn))(jax.random.split(jax.random.PRNGKey(0), 2))
    facts["seeds_buffer_spec"] = list(getattr(seeds.buffer.obs.sharding, "spec", ()))
    facts["axis"] = AXIS
    np.savez(out, **arrays)
    out.with_suffix(".json").write_text(json.dumps(facts))


if __name__ == "__main__":
    main(Path(sys.argv[1]))
