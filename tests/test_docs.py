"""The examples of README.md and docs/extending.md run as written."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
README = REPOSITORY / "README.md"
EXTENDING = REPOSITORY / "docs" / "extending.md"


def python_blocks(path: Path, until: str | None = None) -> list[str]:
    text = path.read_text()
    if until is not None:
        text = text[: text.index(until)]
    return re.findall(r"```python\n(.*?)```", text, flags=re.DOTALL)


def extending_blocks() -> list[str]:
    return python_blocks(EXTENDING, until="## Host predictors")


def test_the_readme_example_is_a_working_predictor():
    (block,) = python_blocks(README)
    check = block + """
import jax
predictor = stay(pred_len=3, num_samples=2)
history = jnp.arange(18.0).reshape(9, 1, 2)
out = predictor.predict({}, jax.random.key(0), history, jnp.ones(1, bool))
assert out.shape == (2, 3, 1, 2) and (out == history[-1]).all()
from crowdjax.predict import available
assert "stay" in available()
print("ok")
"""
    done = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert done.stdout.strip() == "ok", done.stderr


def test_the_extending_examples_register_what_they_say(tmp_path):
    blocks = extending_blocks()
    assert len(blocks) == 4  # a predictor, a controller, a condition, a profile
    plugin = tmp_path / "readme_plugin.py"
    plugin.write_text("\n\n".join(blocks))
    check = """
import jax, jax.numpy as jnp
from crowdjax.plugins import load_plugin
load_plugin(PLUGIN)
from crowdjax.predict import get_predictor
from crowdjax.mpc.controller import get_controller
from crowdjax.profiles import get_profile
from crowdjax.sim.scenarios import get_condition
stay = get_predictor("stay", pred_len=3)
history = jnp.arange(18.0).reshape(9, 1, 2)
assert (stay.predict({}, None, history, jnp.ones(1, bool)) == history[-1]).all()
creep = get_controller("creep")
assert creep.weights_type().speed == 0.3 and creep.default_grid[0][0] == "speed"
from crowdjax.types import ControllerInput, ControllerParams
z = jnp.zeros(2)
inputs = ControllerInput(z, z, jnp.array([3.0, 4.0]), jnp.zeros((1, 2)), jnp.zeros((1, 2)),
                         jnp.ones(1, bool), jnp.zeros((1, 10, 1, 2)), jnp.zeros((1, 10, 2)),
                         jnp.asarray(0.3), jnp.asarray(0.3))
params = ControllerParams(creep.weights_type(), None)
decision, state = creep.plan(params, inputs, jax.random.key(0), creep.init_state(params, None))
assert state == () and jnp.allclose(decision.velocity, jnp.array([0.18, 0.24]))
assert get_condition("head-on").max_humans == 1
assert get_profile("long-horizon").world.num_steps == 600
print("ok")
""".replace("PLUGIN", repr(str(plugin)))
    done = subprocess.run([sys.executable, "-c", check], capture_output=True, text=True)
    assert done.stdout.strip() == "ok", done.stderr


@pytest.mark.slow  # one closed-loop run of the README's plugin from the command line
def test_the_extending_examples_run_from_the_command_line(tmp_path):
    from crowdjax.cli import main

    plugin = tmp_path / "readme_run.py"
    plugin.write_text("\n\n".join(extending_blocks()))
    out = tmp_path / "out"
    arguments = ["run", "--plugin", str(plugin), "--smoke", "--trials", "2"]
    arguments += ["--profile", "long-horizon", "--conditions", "head-on,cooperative"]
    arguments += ["--predictors", "stay,cv", "--controller", "creep", "--out", str(out)]
    assert main(arguments) == 0
    trials = pd.read_csv(out / "trials.csv")
    assert set(trials.condition) == {"head-on", "cooperative"} and trials.finite.all()
    assert set(trials.predictor) == {"stay", "cv"}
    assert trials.weights.eq("speed=0.3").all()  # the controller's own default weights
    assert (trials.mean_speed <= 0.3 + 1e-5).all()
