"""The scene env: xi reaches exactly the named MjModel fields, the batched model equals
per-episode models, bad scene files are one line and exit 2, and the pieces around it
(registry, presets, examples, train_step) work with it."""
import dataclasses
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

import envs
from envs.scene import SceneEnv

pytestmark = pytest.mark.mjx  # MuJoCo-MJX physics: run in the `-m mjx` process (conftest.py)

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

# A box that slides on the floor (x, z) and a pendulum whose tip mass and position are unknown.
MJCF = """
<mujoco model="test_scene">
  <option timestep="0.01"/>
  <worldbody>
    <geom name="floor" type="plane" size="2 2 0.1" friction="0.01 0.005 0.0001"/>
    <geom name="wall" type="box" pos="0.3 0 0.1" size="0.02 0.5 0.1"/>
    <body name="box" pos="0 0 0.05">
      <joint name="box_x" type="slide" axis="1 0 0"/>
      <joint name="box_z" type="slide" axis="0 0 1"/>
      <geom name="box" type="box" size="0.05 0.05 0.05" mass="1"/>
    </body>
    <body name="arm" pos="0 1 1">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom name="arm" type="capsule" fromto="0 0 0 0 0 -0.5" size="0.01" mass="0.05" contype="0" conaffinity="0"/>
      <body name="tip" pos="0 0 -0.5">
        <geom name="tip" type="sphere" size="0.04" mass="1" contype="0" conaffinity="0"/>
      </body>
    </body>
  </worldbody>
  <actuator>
    <motor name="push" joint="box_x" ctrlrange="-8 8"/>
    <motor name="torque" joint="hinge" ctrlrange="-1 3"/>
  </actuator>
  <sensor>
    <jointvel name="hinge_vel" joint="hinge"/>
  </sensor>
</mujoco>
"""

# The same with a ball joint first, so that dof addresses differ from joint ids (dof_ fields
# must use the former); only for the tests that do not step (a ball joint makes MJX compile slowly).
SPINNER = """
    <body name="spinner" pos="0 -1 1">
      <joint name="ball" type="ball" damping="0.5"/>
      <geom name="spinner" type="capsule" fromto="0 0 0 0.2 0 0" size="0.02" contype="0" conaffinity="0"/>
    </body>"""
MJCF_BALL = MJCF.replace("<worldbody>", "<worldbody>" + SPINNER)

UNKNOWNS = """
[[unknown]]
field = "geom_friction"
name = "box"
elements = [0]
low = 0.05
high = 0.45

[[unknown]]
field = "body_mass"
name = "tip"
low = 0.5
high = 2.0

[[unknown]]
field = "body_pos"
name = "tip"
elements = "0:2"
low = [-0.1, -0.05]
high = [0.1, 0.05]

[[unknown]]
field = "dof_damping"
name = "hinge"
low = 0.01
high = 0.5
"""

SCENE = f"""
name = "test"
mjcf = "scene.xml"
episode_length = 6
substeps = 2
{UNKNOWNS}
[observation]
sensors = ["hinge_vel"]

[costs]
contact_geoms = ["wall"]

[presets.cpu]
iterations = 3
num_envs = 4
[presets.cpu.model]
hidden = [16, 16]
"""


def write_scene(directory: Path, toml: str = SCENE, mjcf: str = MJCF) -> Path:
    (directory / "scene.xml").write_text(mjcf)
    path = directory / "scene.toml"
    path.write_text(toml)
    return path


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    return envs.make("scene", scene=write_scene(tmp_path_factory.mktemp("scene")))


@pytest.fixture(scope="module")
def batched(env):
    """The scene's reset and step over a batch of 3 episodes, compiled once for the module."""
    return jax.jit(jax.vmap(env.reset)), jax.jit(jax.vmap(env.step))


@pytest.fixture(scope="module")
def ball_env(tmp_path_factory):
    return envs.make("scene", scene=write_scene(tmp_path_factory.mktemp("ball_scene"), mjcf=MJCF_BALL))


def named_model(xi, mjcf: str = MJCF) -> mujoco.MjModel:
    """The oracle: the scene's MuJoCo model with the unknowns set through MuJoCo's named
    accessors (independent of envs.scene_domain's index arithmetic)."""
    m = mujoco.MjModel.from_xml_string(mjcf)
    m.geom("box").friction[0] = xi[0]
    m.body("tip").mass[0] = xi[1]
    m.body("tip").pos[0:2] = xi[2:4]
    m.dof_damping[m.joint("hinge").dofadr[0]] = xi[4]
    return m


def test_sizes_and_labels(env):
    assert (env.obs_size, env.action_size, env.xi_size, env.episode_length) == (3 + 3 + 1, 2, 5, 6)  # qpos, qvel (box_x, box_z, hinge), hinge_vel
    assert env.dt == pytest.approx(0.02)
    assert env.xi_labels() == ("geom_friction[box][0]", "body_mass[tip]", "body_pos[tip][0]", "body_pos[tip][1]",
                               "dof_damping[hinge]")
    xi = jax.vmap(env.sample_domain)(jax.random.split(jax.random.PRNGKey(0), 256))
    low, high = np.array([0.05, 0.5, -0.1, -0.05, 0.01]), np.array([0.45, 2.0, 0.1, 0.05, 0.5])
    assert np.all(np.asarray(xi) >= low) and np.all(np.asarray(xi) <= high)


def test_xi_reaches_exactly_the_named_fields_and_nothing_else(ball_env):
    env = ball_env
    assert env.mj_model.joint("hinge").dofadr[0] != env.mj_model.joint("hinge").id
    xi = np.array([0.37, 1.7, 0.08, -0.03, 0.42], np.float32)
    model = env.domain_model(jnp.asarray(xi))
    oracle = named_model(xi, MJCF_BALL)
    base = env.mjx_model
    named = {"geom_friction", "body_mass", "body_pos", "dof_damping"}
    for field in dataclasses.fields(base):
        new, old = getattr(model, field.name), getattr(base, field.name)
        if field.name in named:
            np.testing.assert_allclose(np.asarray(new), getattr(oracle, field.name).astype(np.float32), rtol=0,
                                       atol=1e-7, err_msg=field.name)
            assert not np.array_equal(np.asarray(new), np.asarray(old)), field.name
        else:
            assert new is old, f"{field.name} changed"  # the very same shared array


def test_batched_models_batch_only_the_named_fields_and_equal_per_episode_models(ball_env):
    env = ball_env
    xis = jax.vmap(env.sample_domain)(jax.random.split(jax.random.PRNGKey(3), 3))
    # out_axes=None on any other field would raise: only the named fields carry a batch axis.
    batched = jax.vmap(env.domain_model, out_axes=env.model_in_axes())(xis)
    for i in range(3):
        single = env.domain_model(xis[i])
        for name in ("geom_friction", "body_mass", "body_pos", "dof_damping"):
            np.testing.assert_array_equal(np.asarray(getattr(batched, name))[i], np.asarray(getattr(single, name)))


def test_batched_rollout_equals_per_episode_models(env, batched):
    """Three episodes of different xi stepped together (vmap, as the trainer does) equal each
    episode stepped alone with its own MJX model built from the named-accessor oracle."""
    xis = np.array([[0.05, 0.5, -0.1, 0.05, 0.01], [0.25, 1.2, 0.0, 0.0, 0.2], [0.45, 2.0, 0.1, -0.05, 0.5]],
                   np.float32)
    actions = np.tile(np.array([[0.9, 1.0]], np.float32), (env.episode_length, 1))  # push +x, torque 3 N m
    reset, step = batched
    state = reset(jax.random.split(jax.random.PRNGKey(0), 3), jnp.asarray(xis))
    obs = []
    for a in actions:
        state = step(state, jnp.broadcast_to(jnp.asarray(a), (3, 2)))
        obs.append(np.asarray(state.obs))
    batched = np.stack(obs, axis=1)  # (3, T, obs)

    mjx_step, mjx_forward = jax.jit(mjx.step), jax.jit(mjx.forward)
    for i in range(3):
        mj_model = named_model(xis[i])
        model, data = mjx.put_model(mj_model, impl="jax"), mjx.make_data(mj_model, impl="jax")
        ctrl = np.array([8.0 * actions[0, 0], 1.0 + 2.0 * actions[0, 1]], np.float32)  # mid + half * a
        data = data.replace(ctrl=jnp.asarray(ctrl))
        for t in range(env.episode_length):
            for _ in range(2):  # substeps
                data = mjx_step(model, data)
            obs = np.concatenate([data.qpos, data.qvel, mjx_forward(model, data).sensordata])
            # float32 contact solves under vmap and alone differ by ~1e-5 (the box's vertical velocity)
            np.testing.assert_allclose(batched[i, t], obs, rtol=1e-3, atol=2e-4, err_msg=f"episode {i} step {t}")
    # The friction reaches the physics: the same push slides the box farther on low friction.
    x = env.mj_model.joint("box_x").qposadr[0]
    assert batched[0, -1, x] > batched[1, -1, x] > batched[2, -1, x]


def test_contact_cost_counts_only_the_named_geoms(batched):
    reset, step = batched  # three copies of one episode: the batch the module compiled
    state = reset(jax.random.split(jax.random.PRNGKey(0), 3), jnp.tile(jnp.asarray([0.05, 1.0, 0.0, 0.0, 0.1]), (3, 1)))
    costs = []
    for _ in range(40):  # full push toward the wall at x = 0.3 (the box also touches the floor throughout)
        state = step(state, jnp.tile(jnp.asarray([1.0, 0.0]), (3, 1)))
        costs.append(float(state.info["contact_cost"][0]))
    assert costs[0] == 0.0 and max(costs) > 1.0  # floor contact never counts, the wall's does
    assert float(state.info["control_cost"][0]) == pytest.approx(1.0)


def test_make_replace_and_errors(env, tmp_path):
    with pytest.raises(ValueError, match="needs scene=PATH.toml"):
        envs.make("scene")
    short = env.replace(episode_length=3, substeps=1)
    assert (short.episode_length, short.dt, short.xi_size) == (3, pytest.approx(0.01), 5)
    with pytest.raises(ValueError, match="no option"):
        env.replace(bogus=1)
    assert SceneEnv(env.scene) == env and hash(SceneEnv(env.scene)) == hash(env)


# --- bad scene files: one line, exit 2, nothing written ---------------------------------

BAD = [
    ("geom_frction", "box", "elements = [0]", "0.1", "0.2",
     "unknown field 'geom_frction'; did you mean geom_friction"),
    ("body_mas", "tip", "", "0.1", "0.2", "unknown field 'body_mas'; did you mean body_mass? float body fields: body_pos"),
    ("mass", "tip", "", "0.1", "0.2", "unknown field 'mass'"),
    ("geom_friction", "pock", "elements = [0]", "0.1", "0.2",
     "no geom named 'pock' in the MJCF; geoms: floor, wall, box, arm, tip"),
    ("dof_damping", "hinj", "", "0.1", "0.2", "no joint named 'hinj' in the MJCF; joints: box_x, box_z, hinge"),
    ("geom_friction", "box", "elements = [3]", "0.1", "0.2",
     "element(s) [3] out of range: geom_friction has 3 values per object (elements 0..2)"),
    ("body_pos", "tip", "elements = \"2:4\"", "0.1", "0.2", "element(s) [3] out of range: body_pos has 3 values"),
    ("geom_friction", "box", "", "0.1", "0.2", "geom_friction has 3 values per object; say which with elements"),
    ("body_mass", "tip", "elements = [0]", "0.1", "0.2", "body_mass has one value per object; give no elements"),
    ("body_mass", "tip", "", "2.0", "0.5", "body_mass) of 'tip' has an empty range for its value: low 2.0 must be < high 0.5"),
    ("geom_friction", "box", "elements = [0, 1]", "[0.1, 0.3]", "[0.2, 0.3]",
     "has an empty range for element 1: low 0.3 must be < high 0.3"),
    ("geom_friction", "box", "elements = [0]", "[0.1, 0.2]", "0.3", "low has 2 values for 1 element(s)"),
]


def bad_unknown(field, name, elements, low, high):
    return f"""mjcf = "scene.xml"
[[unknown]]
field = "{field}"
name = "{name}"
{elements}
low = {low}
high = {high}
"""


def call(tool, argv, capsys):
    try:
        code = tool.main(argv)
    except SystemExit as exit_:
        code = exit_.code
    return code, capsys.readouterr().err.strip()


@pytest.mark.parametrize("field, name, elements, low, high, expected", BAD)
def test_bad_unknowns_are_one_line_and_exit_2(field, name, elements, low, high, expected, tmp_path, monkeypatch,
                                              capsys):
    from experiments import run

    scene = write_scene(tmp_path, bad_unknown(field, name, elements, low, high))
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    code, err = call(run, ["--env", "scene", "--scene", str(scene)], capsys)
    assert code == 2 and err.startswith("error: ") and "\n" not in err and "Traceback" not in err, err
    assert expected in err, err
    assert os.listdir(work) == []


@pytest.mark.parametrize("toml, expected", [
    (SCENE.replace('sensors = ["hinge_vel"]', 'sensors = ["tip_vel"]'),
     "[observation] sensors: no sensor named 'tip_vel' in the MJCF; sensors: hinge_vel"),
    (SCENE.replace('contact_geoms = ["wall"]', 'contact_geoms = ["door"]'), "no geom named 'door'"),
    (SCENE.replace('episode_length = 6', 'episode_length = 6\nepisode_lenght = 7'),
     "unknown key(s) episode_lenght in the scene file; allowed: name, mjcf"),
    (SCENE.replace('mjcf = "scene.xml"', 'mjcf = "nowhere.xml"'), "no MJCF file"),
    (SCENE.replace('episode_length = 6', 'episode_length = "six"'), "episode_length must be an integer"),
    (SCENE.replace("num_envs = 4", "num_envz = 4"), "[presets.cpu]"),
    ("mjcf = \"scene.xml\"\n", "no [[unknown]] given"),
    ("mjcf = [", "is not valid TOML"),
])
def test_bad_scene_files_are_one_line_and_exit_2(toml, expected, tmp_path, monkeypatch, capsys):
    from experiments import run
    from experiments.evaluate import cli as evaluate

    scene = write_scene(tmp_path, toml)
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    for tool in (run, evaluate):
        code, err = call(tool, ["--env", "scene", "--scene", str(scene)], capsys)
        assert code == 2 and err.startswith("error: ") and "\n" not in err, err
        assert expected in err, err
    assert os.listdir(work) == []


def test_scene_flag_must_match_the_env(tmp_path, monkeypatch, capsys):
    from experiments import run

    monkeypatch.chdir(tmp_path)
    assert call(run, ["--env", "scene"], capsys) == (2, "error: --env scene needs --scene FILE.toml (docs/scene.md)")
    code, err = call(run, ["--env", "spots", "--scene", "x.toml"], capsys)
    assert code == 2 and "--scene is only for --env scene" in err
    code, err = call(run, ["--env", "scene", "--scene", "missing.toml"], capsys)
    assert code == 2 and "no scene file" in err and "missing.toml" in err
    assert os.listdir(tmp_path) == []


# --- presets, examples, training --------------------------------------------------------


def test_scene_presets_apply_the_file_over_the_base(tmp_path):
    from experiments.configs import scene as scene_presets

    path = write_scene(tmp_path)
    preset = scene_presets.get(path, "cpu")
    base = scene_presets.base_preset("cpu")
    assert (preset.iterations, preset.train.num_envs, preset.train.model.hidden) == (3, 4, (16, 16))
    assert preset.train.model.latent_size == base.train.model.latent_size
    assert preset.env_overrides == {"scene": str(path.resolve())}
    assert scene_presets.get(path, "gpu").train == scene_presets.base_preset("gpu").train  # no [presets.gpu]


@pytest.mark.parametrize("example", ["pendulum/pendulum.toml", "slider/slider.toml"])
def test_examples_load_and_their_presets_are_small(example):
    from experiments.configs import scene as scene_presets

    env = envs.make("scene", scene=EXAMPLES / example)
    preset = scene_presets.get(EXAMPLES / example, "cpu")
    assert preset.train.num_envs <= 64 and preset.iterations <= 300
    assert env.xi_size >= 1 and env.action_size >= 1 and env.obs_size >= 1


def test_make_train_runs_unchanged_on_a_scene(env):
    from experiments.configs import scene as scene_presets
    from domcur_jax.train import make_train

    config = dataclasses.replace(scene_presets.base_preset("cpu").train, num_envs=4, buffer_episodes=16,
                                 model_warmup=1, clip_ramp=1)
    short = env.replace(episode_length=4)
    init_fn, train_step = make_train(short, config)
    ts = init_fn(jax.random.PRNGKey(0))
    for _ in range(2):  # a model-only warm-up iteration, then one with PPO
        ts, metrics = train_step(ts)
    assert int(ts.iteration) == 2 and int(metrics["nonfinite_episodes"]) == 0
    assert np.isfinite(float(metrics["model_loss"]))
