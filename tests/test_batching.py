"""Batching modes give the same results as a plain vmap, whatever the pytree."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from domcur_jax import batching


def per_env(key, x):
    # A pytree output with a zero-size leaf, as mjx.Data has (contact arrays with no contacts).
    noise = jax.random.normal(key, (3,))
    return {"y": jnp.sin(x) + noise.sum(), "z": x[:, None] * noise[None], "empty": jnp.zeros((0, 4))}


@pytest.mark.parametrize("mode", ["vmap", "map", "map_vmap"])
def test_modes_agree_with_vmap(mode):
    keys = jax.random.split(jax.random.PRNGKey(0), 8)
    x = jnp.arange(16.0).reshape(8, 2)
    expected = jax.vmap(per_env)(keys, x)
    got = jax.jit(batching.batched(per_env, mode, chunk=4))(keys, x)
    assert jax.tree.structure(got) == jax.tree.structure(expected)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(expected)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-6)


def test_map_vmap_needs_a_multiple_of_the_chunk():
    keys = jax.random.split(jax.random.PRNGKey(0), 6)
    with pytest.raises(ValueError, match="multiple of env_batching_chunk"):
        batching.batched(per_env, "map_vmap", chunk=4)(keys, jnp.zeros((6, 2)))


def test_auto_resolves_by_backend_and_env_preference():
    class Mjx:
        preferred_cpu_batching = "map"

    class Pure:
        pass

    assert batching.resolve("auto", Mjx(), backend="gpu") == "vmap"
    assert batching.resolve("auto", Mjx(), backend="cpu") == "map"
    assert batching.resolve("auto", Pure(), backend="cpu") == "vmap"
    assert batching.resolve("map_vmap", Pure(), backend="gpu") == "map_vmap"
    with pytest.raises(ValueError, match="allowed: auto, vmap, map, map_vmap"):
        batching.resolve("threads", Pure())
