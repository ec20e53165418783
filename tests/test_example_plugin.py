"""examples/crowdjax_kf: a plugin package (a Kalman-filter predictor, a stop-and-go controller)
that a user installs and runs from the command line without touching crowdjax."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from test_install import fresh_environment, run

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "crowdjax_kf"
sys.path.insert(0, str(EXAMPLE))  # the plugin importable in this process, as --plugin would

import crowdjax_kf  # noqa: E402, F401  (registers kf and stop-and-go)

from crowdjax.predict import get_predictor  # noqa: E402
from crowdjax.types import ControllerInput, ControllerParams  # noqa: E402


def _line_history(steps: int = 9):
    """Two agents walking straight lines (metres per grid step): the second seen late."""
    t = jnp.arange(steps, dtype=jnp.float32)[:, None]
    first = jnp.concatenate([0.3 * t, 0 * t], axis=-1)
    second = jnp.concatenate([0 * t, 1 + 0.1 * t], axis=-1)
    valid = jnp.ones((steps, 2), bool).at[:4, 1].set(False)
    return jnp.stack([first, second], axis=1), valid


def test_kalman_filter_on_straight_lines_is_constant_velocity():
    history, valid = _line_history()
    kf = get_predictor("kf", pred_len=3, num_samples=1)
    cv = get_predictor("cv", pred_len=3)
    params = kf.init(jax.random.key(0))
    ours = jax.jit(kf.predict)(params, jax.random.key(1), history, valid)
    theirs = cv.predict({}, jax.random.key(1), history, valid)
    np.testing.assert_allclose(ours, theirs, atol=1e-3)  # noise-free lines: the filter's mean


def test_kalman_samples_spread_with_the_process_noise():
    history, valid = _line_history()
    kf = get_predictor("kf", pred_len=3, num_samples=200)
    spreads = []
    for noise in (1e-4, 1e-1):
        params = {"process_noise": jnp.asarray(noise), "measurement_noise": jnp.asarray(0.0025)}
        samples = jax.jit(kf.predict)(params, jax.random.key(2), history, valid)
        np.testing.assert_allclose(samples.mean(0)[:, 0], [[2.7, 0], [3.0, 0], [3.3, 0]], atol=0.1)
        spreads.append(float(samples[:, -1].std(0).mean()))
    assert spreads[1] > 3 * spreads[0]


def _inputs(human_samples):
    return ControllerInput(
        robot_position=jnp.zeros(2),
        robot_velocity=jnp.zeros(2),
        goal=jnp.array([4.0, 0.0]),
        human_position=jnp.array([[10.0, 10.0]]),
        human_velocity=jnp.zeros((1, 2)),
        human_valid=jnp.array([True]),
        human_samples=human_samples,
        ego_samples=jnp.zeros((1, 10, 2)),
        robot_radius=jnp.asarray(0.3),
        human_radius=jnp.asarray(0.3),
    )


def test_stop_and_go_stops_only_for_a_predicted_person_on_its_path():
    from crowdjax.mpc.controller import get_controller
    from crowdjax_kf.stop_and_go import StopAndGoWeights

    controller = get_controller("stop-and-go")
    times = jnp.asarray(controller.rollout_times)
    far = jnp.broadcast_to(jnp.array([10.0, 10.0]), (1, 10, 1, 2))
    crossing = jnp.zeros((2, 10, 1, 2)).at[1, :, 0, 0].set(0.8 * times)  # sample 1 on the path
    params = ControllerParams(StopAndGoWeights(), None)
    (go, _), (stop, _) = (controller.plan(params, _inputs(h), None, ()) for h in (far, crossing))
    np.testing.assert_allclose(go.velocity, [0.8, 0.0], atol=1e-6)
    np.testing.assert_array_equal(stop.velocity, [0.0, 0.0])


@pytest.mark.slow  # installs the example into a fresh environment and runs two commands
def test_the_installed_plugin_runs_from_the_command_line(tmp_path):
    """``pip install examples/crowdjax_kf``, then plain ``crowdjax`` commands find kf and
    stop-and-go through the entry point (no --plugin, no edit of crowdjax)."""
    source = tmp_path / "source"  # a copy: a build writes next to its sources
    shutil.copytree(EXAMPLE, source, ignore=shutil.ignore_patterns("__pycache__", "*.egg-info"))
    pip_wheel = ["-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index"]
    run([sys.executable, *pip_wheel, "-w", tmp_path / "wheels", "."], source)
    (wheel,) = (tmp_path / "wheels").glob("crowdjax_kf-*.whl")
    python = fresh_environment(tmp_path / "environment")
    install = ["-m", "pip", "install", "--no-deps", "--no-index"]
    run([python, *install, wheel], tmp_path)
    work = tmp_path / "work"
    work.mkdir()
    listing = run([python, "-m", "crowdjax.cli", "plugins"], work)
    assert any(line.split()[:2] == ["kf", "crowdjax_kf.kalman"] for line in listing.splitlines())
    assert "installed plugins (entry points crowdjax.plugins): kf (crowdjax_kf)" in listing
    common = ["--smoke", "--trials", "2", "--conditions", "cooperative,aggressive"]
    run([python, "-m", "crowdjax.cli", "run", *common, "--predictors", "kf,cv",
         "--out", work / "run"], work)
    trials = pd.read_csv(work / "run" / "trials.csv")
    assert set(trials.predictor) == {"kf", "cv"} and trials.finite.all()
    assert "`kf` against `cv`" in (work / "run" / "report.md").read_text()
    run([python, "-m", "crowdjax.cli", "sweep", *common, "--predictors", "kf",
         "--controller", "stop-and-go", "--grid", "stop_distance=0.6,1.2",
         "--out", work / "sweep"], work)
    sweep = pd.read_csv(work / "sweep" / "sweep.csv")
    assert sweep.weights.nunique() == 2 and sweep.weights.str.contains("stop_distance").all()
    again = work / "kf_again.py"  # a second registration of kf: refused in one line
    again.write_text("from crowdjax.predict import register\n\n@register('kf')\ndef f():\n    pass\n")
    done = subprocess.run(
        [python, "-m", "crowdjax.cli", "run", "--plugin", again, "--out", work / "x"],
        cwd=work,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 2 and len(done.stderr.splitlines()) == 1, done.stderr
    assert "predictor 'kf' is registered twice: by crowdjax_kf.kalman" in done.stderr
