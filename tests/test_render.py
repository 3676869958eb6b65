"""experiments.render: replaying a run's evaluation (same xi as summary.json), the spots animation,
a short findbox video through MuJoCo's offscreen renderer, and the one-line errors (no OpenGL,
bad input)."""
import json
import os
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from experiments import run
from experiments.render import cli as render
from experiments.render import gl_backend
from experiments.render.replay import replay, summary_mismatches
from experiments.run_dir import read_run
from experiments.train.cli import build_parser
from experiments.train.plan import plan_from_args
from experiments.train.start import config_record

REPO = Path(__file__).resolve().parents[1]
# The subprocesses (fresh ones: mujoco reads MUJOCO_GL at import) exec at once; JAX's warning
# about forking a threaded process does not apply.
pytestmark = pytest.mark.filterwarnings("ignore:os.fork:RuntimeWarning")
TINY_SPOTS = ["--env", "spots", "--iterations", "2", "--num-envs", "8", "--eval-episodes", "6",
              "--checkpoint-every", "0"]


def call(argv, capsys):
    try:
        code = render.main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err.strip()


@pytest.fixture(scope="module")
def spots_run(tmp_path_factory):
    """A finished tiny spots run with only the lean policy export (read-only for the tests)."""
    out = tmp_path_factory.mktemp("spots") / "run"
    assert run.main(TINY_SPOTS + ["--out", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def findbox_run(tmp_path_factory):
    """A findbox run directory as experiments.run writes it, holding the initial policy (no
    training: an MJX train_step takes minutes to compile on a CPU): 2 evaluation episodes of 4 steps."""
    from domcur_jax import checkpoint
    from domcur_jax.train import make_train
    import envs

    out = tmp_path_factory.mktemp("findbox") / "run"
    plan = plan_from_args(build_parser().parse_args(
        ["--env", "findbox", "--num-envs", "2", "--eval-episodes", "2", "--eval-steps", "4", "--out", str(out)]))
    out.mkdir(parents=True)
    (out / "config.json").write_text(json.dumps(config_record(plan)))
    init_fn, _ = make_train(envs.make("findbox", **plan.env_overrides), plan.train_config, buffer_episodes=2)
    checkpoint.save_policy(out / "policy", init_fn(jax.random.PRNGKey(plan.seed)))
    return out


def gl_problem() -> str | None:
    """Why MuJoCo cannot render here (None if it can), asked of a fresh process: mujoco reads
    MUJOCO_GL once, at its first import, and this process imported it long ago."""
    probe = "from experiments.render import gl_backend\ntry:\n    gl_backend.probe()\nexcept gl_backend.NoGL as e:\n    print(e)"
    result = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True, text=True, timeout=120)
    return result.stdout.strip() or (result.stderr.strip().splitlines() or [None])[-1]


def render_cli(argv, env=None, timeout=600):
    environ = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-m", "experiments.render", *map(str, argv)], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, env=environ)


# --- the replay is the run's evaluation ----------------------------------------------------


def test_replay_reproduces_the_summary_xi_and_r_cur(spots_run):
    from domcur_jax.config import METHODS

    record = json.loads((spots_run / "config.json").read_text())
    summary = json.loads((spots_run / "summary.json").read_text())
    policy = read_run(spots_run, "spots", {}, METHODS)
    rollout = replay(policy, "spots", {}, record["seed"], record["eval_episodes"], record["eval_steps"])
    np.testing.assert_array_equal(np.asarray(rollout.xi[:5]), np.asarray(summary["eval_xi_first5"], np.float32))
    r_cur = float(np.mean(np.asarray(rollout.eps_pre - rollout.eps_post)))
    assert r_cur == pytest.approx(summary["eval_mean_r_cur_per_step"], rel=1e-6)
    assert summary_mismatches(rollout, summary) == []
    # another seed's evaluation key draws other xi, and the check says so
    other = replay(policy, "spots", {}, record["seed"] + 1, record["eval_episodes"], record["eval_steps"])
    problems = summary_mismatches(other, summary)
    assert problems and problems[0].startswith("xi of the first episodes")


def test_the_run_wrote_its_learning_curves(spots_run):
    from PIL import Image

    with Image.open(spots_run / "learning_curves.png") as image:  # 9 x 6 inches at 120 dpi
        assert image.size == (1080, 720)


# --- spots: matplotlib, no OpenGL ------------------------------------------------------------


def test_spots_gif_has_one_frame_per_step_and_episode(spots_run, tmp_path, capsys):
    from PIL import Image

    out = tmp_path / "spots.gif"
    code, printed, err = call([spots_run, "--episodes", "2", "--steps", "5", "--out", out, "--stills", "3"], capsys)
    assert code == 0, err
    assert "same xi and mean r_cur" in printed
    with Image.open(out) as gif:
        assert gif.n_frames == 2 * (5 + 1)
    stills = sorted(tmp_path.glob("spots_frame*.png"))
    assert [p.name for p in stills] == ["spots_frame00000.png", "spots_frame00006.png", "spots_frame00011.png"]
    assert not list(tmp_path.glob(".*partial*"))  # no temporary file left


# --- findbox through MuJoCo's renderer ---------------------------------------------------------


@pytest.mark.mjx
def test_findbox_video_frames_show_the_robot_and_the_box(findbox_run, tmp_path):
    problem = gl_problem()
    if problem:
        pytest.skip(f"no OpenGL backend for MuJoCo here ({problem}); docs/usage.md, 'Rendering episodes', says how to get one")
    import imageio.v2 as imageio

    out = tmp_path / "findbox.mp4"
    result = render_cli([findbox_run, "--episodes", "2", "--steps", "3", "--out", out, "--stills", "2",
                         "--width", "320", "--height", "240"])
    assert result.returncode == 0, result.stderr
    with imageio.get_reader(out) as reader:
        assert reader.count_frames() == 2 * (3 + 1)
    assert f"wrote {out} (8 frames: 2 episodes x 4)" in result.stdout
    stills = sorted(tmp_path.glob("findbox_frame*.png"))
    assert len(stills) == 2
    frame = imageio.imread(stills[-1]).astype(int)
    assert frame.shape == (240, 320, 3)
    r, g, b = frame[..., 0], frame[..., 1], frame[..., 2]
    box = (b > r + 60) & (b > g + 20)  # the box is blue (rgba 0.2 0.45 0.8), nothing else is
    robot = (r > 150) & (abs(r - b) < 25) & (abs(r - g) < 25)  # light grey links
    assert box.sum() > 300 and robot.sum() > 300, (box.sum(), robot.sum())


@pytest.mark.mjx
def test_no_opengl_backend_is_one_line_exit_2_and_writes_nothing(findbox_run, tmp_path):
    out = tmp_path / "never.mp4"
    result = render_cli([findbox_run, "--out", out], env={"MUJOCO_GL": "no-such-backend"}, timeout=300)
    err = result.stderr.strip()
    assert result.returncode == 2, err
    assert err.startswith("error: MUJOCO_GL='no-such-backend' is not a MuJoCo GL backend") and "\n" not in err
    assert "install libegl1" in err and "libosmesa6" in err
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_backend_that_cannot_render_names_what_to_install(monkeypatch):
    import mujoco

    def broken(*args, **kwargs):
        raise ImportError("libOSMesa.so: cannot open shared object file\nsecond line")

    monkeypatch.setenv("MUJOCO_GL", "osmesa")
    monkeypatch.setattr(mujoco, "Renderer", broken)
    with pytest.raises(gl_backend.NoGL) as error:
        gl_backend.probe()
    message = str(error.value)
    assert message.startswith("no OpenGL backend for MuJoCo rendering: MUJOCO_GL='osmesa'") and "\n" not in message
    assert "failed (ImportError: libOSMesa.so: cannot open shared object file)" in message
    assert message.endswith(gl_backend.HINT)


def test_choose_sets_the_first_loadable_backend(monkeypatch):
    monkeypatch.delenv("MUJOCO_GL", raising=False)
    monkeypatch.setattr(gl_backend.ctypes.util, "find_library", lambda name: "libOSMesa.so.8" if name == "OSMesa" else None)
    assert gl_backend.choose() == "osmesa" and os.environ["MUJOCO_GL"] == "osmesa"
    monkeypatch.delenv("MUJOCO_GL")
    monkeypatch.setattr(gl_backend.ctypes.util, "find_library", lambda name: None)
    assert gl_backend.choose() is None and "MUJOCO_GL" not in os.environ
    monkeypatch.setenv("MUJOCO_GL", "egl")  # a given value is kept
    assert gl_backend.choose() == "egl"


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "extra, expected",
    [
        (["--episodes", "7"], "--episodes 7: the run evaluated 6 episodes; allowed: 1 to 6"),
        (["--episodes", "0"], "--episodes must be a positive integer, got 0"),
        (["--steps", "101"], "--steps 101: the evaluation episodes have 100 steps; allowed: 1 to 100"),
        (["--out", "video.avi"], "unknown video format '.avi'; allowed: .mp4, .gif"),
        (["--out", "nowhere/video.mp4"], "--out nowhere/video.mp4: no directory nowhere"),
        (["--stills", "-1"], "--stills must be >= 0, got -1"),
    ],
)
def test_bad_options_are_one_line_exit_2(extra, expected, spots_run, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    code, _, err = call([spots_run, *extra], capsys)
    assert code == 2 and err.startswith("error: ") and expected in err and "\n" not in err, err
    assert list(tmp_path.iterdir()) == []


def test_a_directory_that_is_not_a_run_is_refused(tmp_path, capsys):
    code, _, err = call([tmp_path], capsys)
    assert code == 2 and err == f"error: RUN_DIR {tmp_path}: not a run directory (no config.json)"
    (tmp_path / "seeds.json").write_text('{"seeds": [0, 1]}')
    code, _, err = call([tmp_path], capsys)
    assert code == 2 and "holds several seeds' runs; give one of them" in err and "\n" not in err
