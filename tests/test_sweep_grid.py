"""Sweeps follow the controller (crowdjax.sweep): only the named fields vary, the default grid is
the controller's, any controller's weights and a predictor's numeric options can be swept, and
a predictor decodes only the steps the closed loop reads."""

import dataclasses
import json
from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from crowdjax import cli
from crowdjax.mpc.controller import RELEASED_GRID as CONTROLLER_RELEASED_GRID
from crowdjax.mpc.controller import SAMPLING_GRID
from crowdjax.plugins import load_plugin
from crowdjax.predict import get_predictor
from crowdjax.predict.resample import resample_samples
from crowdjax.profiles import get_profile
from crowdjax.request import Batch, build_predictor
from crowdjax.study import evaluate_settings
from crowdjax.sweep import (
    check_grid,
    parameter_options,
    plan_predictor,
    planning_steps,
    predictor_grid,
    programs,
)

# The default grids of the sampling MPC and of the released MPC (their controllers' own).
DEFAULT_GRID = dict(SAMPLING_GRID)
RELEASED_GRID = dict(CONTROLLER_RELEASED_GRID)
PLUGIN = str(Path(__file__).resolve().parent / "plugin_stopgo.py")


@pytest.fixture
def recorded(monkeypatch, tmp_path):
    """``crowdjax sweep`` up to the library call: the request it makes, no work."""
    import crowdjax.sweep

    calls = []

    def record(request, grid, **options):
        fields = dict(predictors=list(request.predictors), profile=request.profile)
        calls.append(dict(fields, grid=grid, **options))
        request.out.mkdir(parents=True)
        (request.out / "chosen_weights.json").write_text("{}")  # what the command prints

    monkeypatch.setattr(crowdjax.sweep, "run_sweep", record)

    def sweep(*arguments):
        status = cli.main(["sweep", *arguments, "--out", str(tmp_path / "out")])
        return status, calls[-1] if calls else None

    return sweep


def _settings(request, name="cv"):
    grid = check_grid(request["profile"], request["predictors"], request["grid"])[name]
    return grid.settings(request["profile"].wiring(name).weights)


def test_only_the_named_fields_vary_nine_settings_not_36(recorded):
    status, request = recorded(
        "--predictors", "cv", "--danger", "256,1024,4096", "--personal-space", "0,0.1,1"
    )
    assert status == 0
    assert request["grid"] == {"danger": (256.0, 1024.0, 4096.0), "personal_space": (0, 0.1, 1)}
    settings = _settings(request)
    assert len(settings) == 9
    committed = request["profile"].wiring("cv").weights
    assert {(float(s.weights.goal), float(s.weights.consistency)) for s in settings} == {
        (float(committed.goal), float(committed.consistency))
    }
    assert {float(s.weights.danger) for s in settings} == {256.0, 1024.0, 4096.0}


def test_the_default_grid_is_the_controllers_not_the_profiles_name():
    crowdjax, released = get_profile("crowdjax"), get_profile("released")
    assert predictor_grid(crowdjax, "cv", None).weights == DEFAULT_GRID
    assert predictor_grid(released, "sgan-20", {}).weights == RELEASED_GRID
    # a profile named otherwise keeps its controller's grid
    renamed = dataclasses.replace(crowdjax, name="released")
    assert predictor_grid(renamed, "cv", None).weights == DEFAULT_GRID
    assert len(predictor_grid(renamed, "cv", None).settings(renamed.wiring("cv").weights)) == 36
    # the released MPC under the crowdjax profile's world (--controller): its own grid
    from crowdjax.mpc.controller import get_controller

    driven = crowdjax.with_controller(get_controller("released-mpc"))
    assert predictor_grid(driven, "cv", None).weights == RELEASED_GRID


def test_a_controller_without_a_default_grid_asks_for_grid(recorded, capsys):
    status, _ = recorded("--controller", "straight-to-goal", "--predictors", "cv")
    lines = capsys.readouterr().err.splitlines()
    assert status == 2 and len(lines) == 1, lines
    assert "'straight-to-goal'" in lines[0] and "--grid FIELD=V1,V2" in lines[0]
    assert "speed, arrival_time" in lines[0]
    status, request = recorded("--controller", "straight-to-goal", "--grid", "speed=0.5,0.8")
    assert status == 0
    settings = _settings(request)
    assert [float(s.weights.speed) for s in settings] == [0.5, 0.8]
    assert {float(s.weights.arrival_time) for s in settings} == {0.1}  # the default


@pytest.mark.parametrize(
    "arguments, expected",
    [
        (
            ["--grid", "q_goal=1,5"],
            "'q_goal' is not a weight of controller 'sampling-mpc' (predictor 'cv', MpcWeights): "
            "its fields are goal, danger, personal_space, consistency",
        ),
        (["--profile", "released", "--danger", "1,2"], "controller 'released-mpc'"),
        (
            ["--plugin", PLUGIN, "--controller", "stop-go", "--danger", "1,2"],
            "'danger' is not a weight of controller 'stop-go' (predictor 'cv', StopAndGoWeights): "
            "its fields are speed, stop_distance",
        ),
        (
            ["--predictors", "sgan-1", "--grid", "predictor.noise=1"],
            "option 'noise' of predictor 'sgan-1' is not a number; its numeric options: pred_len",
        ),
        (["--grid", "predictor.level=0,1"], "predictor 'cv' has no option 'level'"),
        (["--grid", "predictor.pred_len=2.5"], "takes integers"),
        (["--danger", "1,2", "--grid", "danger=4"], "--grid danger: the field is named twice"),
    ],
    ids=["unknown", "released", "plugin", "not-a-number", "no-option", "integer", "twice"],
)
def test_a_field_the_controller_lacks_is_one_line(recorded, capsys, arguments, expected):
    status, request = recorded(*arguments)
    lines = capsys.readouterr().err.splitlines()
    assert status == 2 and request is None
    assert len(lines) == 1 and lines[0].startswith("crowdjax sweep: error:"), lines
    assert expected in lines[0], lines[0]


def test_a_plugin_controller_is_swept_by_its_own_fields(recorded):
    status, request = recorded(
        "--plugin", PLUGIN, "--controller", "stop-go", "--grid", "stop_distance=0.5,1.5"
    )
    assert status == 0
    settings = _settings(request)
    assert type(settings[0].weights).__name__ == "StopAndGoWeights"
    assert [float(s.weights.stop_distance) for s in settings] == [0.5, 1.5]
    assert {float(s.weights.speed) for s in settings} == {0.8}
    # and with no field named: no default grid, name them
    with pytest.raises(ValueError, match="'stop-go' .* has no default grid"):
        check_grid(request["profile"], ["cv"], {})


def _batch(profile, tmp_path, conditions=("aggressive",), trials=2):
    return Batch(profile, tuple(conditions), trials, True, tmp_path / "chunks")


def test_an_option_the_params_hold_is_one_program(tmp_path):
    """oracle-blend's level is its params' ``level``: every value on the weight axis of one
    program; S-GAN's pred_len fixes a shape: one program per value."""
    profile = get_profile("crowdjax")
    batch = _batch(profile, tmp_path)
    grid = predictor_grid(profile, "oracle-blend", {"danger": (16, 64), "predictor.level": (0, 1)})
    predictor = build_predictor("oracle-blend", profile, None)
    held = parameter_options(batch, "oracle-blend", predictor, grid.options, 0)
    assert held == ("level",)
    settings = grid.settings(profile.wiring("oracle-blend").weights)
    (program,) = programs(batch, "oracle-blend", predictor, settings, held, None, 0)
    assert program.predictor.per_setting_params
    np.testing.assert_array_equal(program.params["level"], [0, 0, 1, 1])
    assert [float(w.danger) for w in program.weights] == [16, 64, 16, 64]

    grid = predictor_grid(profile, "sgan-1", {"predictor.pred_len": (4, 8)})
    predictor = build_predictor("sgan-1", profile, None)
    assert parameter_options(batch, "sgan-1", predictor, grid.options, 0) == ()
    settings = grid.settings(profile.wiring("sgan-1").weights)
    found = programs(batch, "sgan-1", predictor, settings, (), None, 0)
    assert [p.predictor.pred_len for p in found] == [4, 8]
    assert [p.indices for p in found] == [(0,), (1,)]
    assert not any(p.predictor.per_setting_params for p in found)
    # an option held in params is still rebuilt where a condition has its own checkpoint
    loo = dataclasses.replace(batch, checkpoints=(("aggressive", "elsewhere"),))
    assert parameter_options(loo, "sgan-1", predictor, {"level": (0.0,)}, 0) == ()


def test_the_loop_reads_four_prediction_steps_not_three():
    """A prediction every 0.4 s serves four 0.1 s control steps, the last reading it at
    0.3 s + the MPC's 1.0 s: four 0.4 s steps (1.6 s) give the loop exactly what twelve do;
    three (the MPC's horizon alone) clamp its last reads."""
    profile = get_profile("crowdjax")
    config = profile.trial_config("sgan-20")
    assert (planning_steps(config), config.mpc_horizon) == (4, 3)
    released = get_profile("released")
    assert planning_steps(released.trial_config("sgan-20")) == 4
    history = jnp.stack([jnp.array([[0.0, 0.0], [1.0, 0.5]]) * t for t in range(9)])  # moving
    valid = jnp.ones(2, bool)
    now = history[-1]
    times = jnp.asarray(config.controller.rollout_times)
    queries = [offset * config.world.dt + times for offset in range(config.steps_per_prediction)]

    def read(pred_len):
        samples = get_predictor("cv", pred_len=pred_len).predict({}, None, history, valid)
        return np.stack([resample_samples(now, samples, config.grid_seconds, q) for q in queries])

    np.testing.assert_array_equal(read(4), read(12))
    assert not np.allclose(read(3), read(12))


def test_a_sweep_builds_predictors_for_the_steps_the_loop_reads(tmp_path):
    profile = get_profile("crowdjax")
    batch = _batch(profile, tmp_path)
    predictor = build_predictor("sgan-20", profile, None)
    assert predictor.pred_len == 12
    grid = predictor_grid(profile, "sgan-20", {"danger": (16,)})
    plan = plan_predictor(batch, "sgan-20", predictor, grid, None, False, 0)
    assert (plan.steps, plan.full_steps, plan.predictor.pred_len) == (4, 12, 4)
    assert dict(plan.batch.profile.wiring("sgan-20").options)["pred_len"] == 4
    assert plan.batch.profile.wiring("cv") == profile.wiring("cv")  # the others as they were
    full = plan_predictor(batch, "sgan-20", predictor, grid, None, True, 0)
    assert full.predictor.pred_len == 12 and full.batch.profile == profile
    swept = predictor_grid(profile, "sgan-20", {"predictor.pred_len": (6, 12)})
    assert plan_predictor(batch, "sgan-20", predictor, swept, None, False, 0).steps == 12
    released = get_profile("released")  # already 4 steps: nothing to cut
    built = build_predictor("cv", released, None)
    grid = predictor_grid(released, "cv", None)
    plan = plan_predictor(_batch(released, tmp_path), "cv", built, grid, None, False, 0)
    assert plan.steps == plan.full_steps == 4 and plan.batch.profile == released


# --- compiled: slow --------------------------------------------------------------------------

RANKING = ["success", "collision", "safety", "time_to_goal", "ade_mpc", "fde_mpc"]


@pytest.mark.slow  # two programs per predictor
@pytest.mark.parametrize("name", ["cv", "sgan-1"])
def test_truncated_decoding_gives_the_ranking_metrics_of_full_decoding(name, tmp_path):
    profile = get_profile("crowdjax")
    batch = _batch(profile, tmp_path, ("cooperative", "aggressive"))
    predictor = build_predictor(name, profile, None)
    grid = predictor_grid(profile, name, {"danger": (16, 1024)})
    settings = [s.weights for s in grid.settings(profile.wiring(name).weights)]
    plan = plan_predictor(batch, name, predictor, grid, None, False, 0)
    assert plan.predictor.pred_len == 4 < predictor.pred_len
    params = batch.params(predictor, 0)
    full = evaluate_settings(batch, name, predictor, params, settings, 0)
    cut = evaluate_settings(plan.batch, name, plan.predictor, params, settings, 0)
    for metric in RANKING:
        np.testing.assert_allclose(cut[metric], full[metric], rtol=1e-6, err_msg=metric)
    assert np.isfinite(full["safety"]).all() and full["ade_mpc"].shape == (2, 2, 2)


def _sweep_main(tmp_path, *arguments) -> Path:
    out = tmp_path / "out"
    common = ["--smoke", "--trials", "2", "--conditions", "aggressive", "--out", str(out)]
    assert cli.main(["sweep", *common, *arguments]) == 0
    return out


@pytest.mark.slow  # a sweep from the command
def test_the_command_runs_nine_settings(tmp_path):
    out = _sweep_main(
        tmp_path, "--predictors", "cv", "--danger", "256,1024,4096", "--personal-space", "0,0.1,1"
    )
    sweep = pd.read_csv(out / "sweep.csv")
    assert len(sweep) == 9
    assert sweep.weights.str.contains("goal=1 ").all()
    assert sweep.weights.str.endswith("consistency=0").all()
    assert "ade_mpc" in sweep and "ade" not in sweep and "ade_full" not in sweep
    assert (sweep.pred_len == 4).all()
    assert "decodes 4 of its 12 prediction steps" in (out / "sweep.md").read_text()


@pytest.mark.slow  # a sweep from the command
def test_the_command_sweeps_a_plugin_controller(tmp_path):
    load_plugin(PLUGIN)
    out = _sweep_main(
        tmp_path,
        "--plugin",
        PLUGIN,
        "--controller",
        "stop-go",
        "--predictors",
        "cv",
        "--grid",
        "stop_distance=0.5,2",
        "--full-horizon",
    )
    sweep = pd.read_csv(out / "sweep.csv")
    assert list(sweep.weights) == ["speed=0.8 stop_distance=0.5", "speed=0.8 stop_distance=2"]
    assert (sweep.controller == "stop-go").all()
    assert {"ade", "fde", "ade_full", "fde_full"} <= set(sweep) and (sweep.pred_len == 12).all()
    chosen = json.loads((out / "chosen_weights.json").read_text())["chosen"]["cv"]
    assert set(chosen) == {"speed", "stop_distance"} and chosen["stop_distance"] in (0.5, 2.0)


@pytest.mark.slow  # a sweep from the command, and its per-value check
def test_the_command_sweeps_a_predictor_option_in_one_program(tmp_path):
    out = _sweep_main(
        tmp_path, "--predictors", "oracle-blend", "--grid", "predictor.level=0,1", "--danger", "64"
    )
    sweep = pd.read_csv(out / "sweep.csv")
    assert list(sweep["predictor.level"]) == [0.0, 1.0]
    assert (sweep.compiled == "one program (predictor.level a parameter)").all()
    # the known future (aggressive walkers are scripted): the oracle's error is 0
    levels = sweep.set_index("predictor.level")
    assert levels.ade_mpc[1.0] < 1e-6 < levels.ade_mpc[0.0]
    chosen = json.loads((out / "chosen_weights.json").read_text())
    assert chosen["options"]["oracle-blend"]["level"] in (0.0, 1.0)
    # the same numbers as the predictor rebuilt with level 1 and run alone
    profile = get_profile("crowdjax")
    batch = _batch(profile, tmp_path)
    weights = profile.wiring("oracle-blend").weights.replace(danger=64.0)
    alone = get_predictor("oracle-blend", **dict(profile.wiring("oracle-blend").options), level=1)
    host = evaluate_settings(batch, "oracle-blend", alone, alone.init(None), [weights], 0)
    row = sweep[sweep["predictor.level"] == 1.0].iloc[0]
    assert row.safety == pytest.approx(float(host["safety"].mean()), rel=1e-6)
    assert row.ade_mpc == pytest.approx(float(np.nanmean(host["ade_mpc"])), rel=1e-6, abs=1e-9)
