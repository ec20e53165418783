"""crowdjax.show: the frames of one closed-loop trial agree with its record, the animation has
one image per frame, and ``crowdjax show`` refuses bad input in one line."""

from __future__ import annotations

import functools
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from PIL import Image

from crowdjax import plots
from crowdjax.cli import main
from crowdjax.request import Request
from crowdjax.show import TRACK_SECONDS, frames_of, step_inputs, trial_host_data, trial_setup

EVERY = 3
TRIAL = 1


@pytest.fixture(scope="module")
def shown():
    """Trial 1 of the cooperative condition with CV, the profile's --smoke length (8.8 s)."""
    request = Request(conditions=["cooperative"], predictors=["cv"], smoke=True)
    data, config, study = trial_host_data(request, TRIAL)
    frames = frames_of(data, config, study, EVERY, condition="cooperative", predictor="cv")
    return data, config, study, frames


def _end(data) -> int:
    return int(np.asarray(data.record.control.world.active).sum())


def test_frames_follow_the_record(shown):
    data, config, _, frames = shown
    world = data.record.control.world
    end = _end(data)
    assert frames.step[0] == 0 and frames.step[-1] == end
    np.testing.assert_array_equal(np.diff(frames.step)[:-1], EVERY)
    np.testing.assert_allclose(frames.time, frames.step * config.world.dt)
    for f, step in enumerate(frames.step):
        robot = data.scene.robot_position if step == 0 else world.robot_position[step - 1]
        humans = data.scene.human_position if step == 0 else world.human_positions[step - 1]
        np.testing.assert_array_equal(frames.robot_position[f], robot)
        np.testing.assert_array_equal(frames.robot_path[f, step], robot)
        assert np.isnan(frames.robot_path[f, step + 1 :]).all()
        np.testing.assert_array_equal(frames.human_position[f], humans)
        # the track ends at the human's position now and reaches back TRACK_SECONDS
        np.testing.assert_array_equal(frames.human_track[f, -1], humans)
        drawn = np.isfinite(frames.human_track[f, :, 0, 0]).sum()
        assert drawn == min(step, round(TRACK_SECONDS / config.world.dt)) + 1
    valid = np.broadcast_to(data.scene.human_valid, frames.human_visible.shape)
    np.testing.assert_array_equal(frames.human_visible, valid)


def test_the_scene_figure_is_the_run_s_trial_0_called_alone(shown):
    """The study's scene figure comes from show's one-trial call (the batch records none of
    it): recorded prediction ``snapshot_record``'s samples, the history up to it, the candidates
    planned at its step and the chosen one, for trial 0 of the run's first condition."""
    from crowdjax.metrics import TrialMetrics
    from crowdjax.request import prepare
    from crowdjax.show import scene_figure
    from crowdjax.study import _scene_figure

    assert "snapshot" not in TrialMetrics._fields
    data, config, _, _ = shown
    figure = scene_figure(data, config)
    ticks, index = data.record.ticks, config.snapshot_record
    step = int(ticks.step[index])
    assert step > 0 and len(figure["history"]) == min(index + 1, config.history_length)
    np.testing.assert_array_equal(figure["history"][-1], ticks.positions[index])
    np.testing.assert_array_equal(figure["samples"], ticks.samples[index])
    np.testing.assert_array_equal(figure["rollouts"], data.rollouts[step])
    assert figure["choice"] == data.record.control.choice[step]
    assert figure["time"] == pytest.approx(step * config.world.dt)
    np.testing.assert_array_equal(figure["valid"][1:], ticks.observed[index, 1:] > 0)
    assert figure["valid"][0]
    request = Request(conditions=["cooperative"], predictors=["cv"], smoke=True)
    batch = prepare(request)
    ((name, predictor),) = batch.predictors
    ran = _scene_figure(batch, name, predictor, request.profile.wiring(name).weights, 0)
    alone, config, _ = trial_host_data(request, 0)
    assert ran.keys() == figure.keys()
    for key, value in scene_figure(alone, config).items():
        np.testing.assert_array_equal(ran[key], value, err_msg=key)
    assert not np.array_equal(ran["history"], figure["history"])  # trial 0, not trial 1


def test_safety_so_far_is_the_running_min(shown):
    data, config, study, frames = shown
    world = data.record.control.world
    radii = study.sim.robot_radius + study.sim.human_radius
    assert frames.safety[0] == np.inf  # before the first step
    for f, step in enumerate(frames.step[1:], start=1):
        expected = np.min(world.min_distance[:step]) - radii
        np.testing.assert_allclose(frames.safety[f], expected, rtol=1e-6)
        assert frames.collided[f] == (expected < 0)
    assert np.all(np.diff(frames.safety) <= 0)
    # the last frame's value is the trial's Safety metric
    from crowdjax.metrics import trial_metrics

    metrics = jax.jit(
        functools.partial(
            trial_metrics,
            robot_radius=study.sim.robot_radius,
            human_radius=study.sim.human_radius,
            dt=config.world.dt,
            stride=config.history_stride,
            mpc_horizon=config.mpc_horizon,
            score_window=config.score_window,
        )
    )(data.record, data.scene)
    np.testing.assert_allclose(frames.safety[-1], metrics.safety, rtol=1e-6)
    assert frames.collided[-1] == bool(data.record.collided)
    assert frames.outcome.split()[0] in ("success", "timeout", "collision")
    assert frames.success[-1] == bool(data.record.success) and not frames.success[:-1].any()


def test_chosen_rollout_is_the_recorded_choice(shown):
    data, config, study, frames = shown
    control = data.record.control
    planned = frames.step < _end(data)
    assert not planned[-1] and frames.choice[-1] == -1
    np.testing.assert_array_equal(frames.choice[planned], control.choice[frames.step[planned]])
    # the candidates of a frame are the controller's, from the state it planned in
    inputs = step_inputs(data.record, data.scene, study)
    for f in np.flatnonzero(planned)[:: max(1, planned.sum() // 4)]:
        one = jax.tree.map(lambda x, step=frames.step[f]: x[step], inputs)
        np.testing.assert_array_equal(one.robot_position, frames.robot_position[f])
        expected = np.asarray(config.controller.rollouts(one))
        np.testing.assert_allclose(frames.rollouts[f], expected, atol=1e-6)
        chosen = frames.rollouts[f, frames.choice[f]]
        # the chosen candidate's first step is where the robot's command took it
        step = frames.step[f]
        np.testing.assert_allclose(
            chosen[0] - frames.robot_position[f],
            control.velocity[step] * config.controller.rollout_times[0],
            atol=1e-5,
        )


def test_step_inputs_are_the_state_the_controller_saw(shown):
    """The released MPC's candidates turn with the robot's velocity: the inputs hold the last
    applied velocity before each step (zero at the start); vmapped equals a loop."""
    from crowdjax.config import ReleasedMpcConfig
    from crowdjax.mpc.controller import released_mpc

    data, _, study, _ = shown
    world = data.record.control.world
    inputs = step_inputs(data.record, data.scene, study)
    np.testing.assert_array_equal(inputs.robot_velocity[0], [0.0, 0.0])
    np.testing.assert_array_equal(inputs.robot_velocity[1:], world.robot_velocity[:-1])
    np.testing.assert_array_equal(inputs.robot_position[1:], world.robot_position[:-1])
    controller = released_mpc(ReleasedMpcConfig())
    batched = jax.jit(jax.vmap(controller.rollouts))(inputs)
    single = jax.jit(controller.rollouts)
    for step in (0, 5, 40):
        one = jax.tree.map(lambda x, step=step: jnp.asarray(x[step]), inputs)
        np.testing.assert_allclose(batched[step], single(one), atol=1e-6)
    still = jax.tree.map(lambda x: jnp.asarray(x[40]), inputs)
    still = still._replace(robot_velocity=jnp.zeros(2))
    assert not np.allclose(batched[40], single(still), atol=1e-3)  # the velocity is used


def test_samples_are_the_latest_recorded_prediction(shown):
    data, _, _, frames = shown
    ticks = data.record.ticks
    for f, step in enumerate(frames.step):
        index = int(np.flatnonzero((ticks.step <= step) & (ticks.step < _end(data)))[-1])
        np.testing.assert_array_equal(frames.samples[f, :, 1:], ticks.samples[index][:, :, 1:])
        np.testing.assert_array_equal(frames.samples[f, :, 0], ticks.positions[index][None, 1:])
    assert frames.has_prediction.all()


def test_absent_humans_are_not_drawn(shown):
    """With the world's presence record (``StepOutput.human_present``), a human is drawn and
    tracked only while present."""
    data, config, study, _ = shown
    world = data.record.control.world
    present = np.ones(np.asarray(world.human_positions).shape[:2], bool)
    present[10:30, 0] = False  # human 0 away after steps 11..30
    fields = [name for name in world._fields if name != "human_present"]
    World = NamedTuple("World", [(name, object) for name in (*fields, "human_present")])
    with_presence = World(*(getattr(world, name) for name in fields), present)
    record = data.record._replace(control=data.record.control._replace(world=with_presence))
    frames = frames_of(data._replace(record=record), config, study, 1)
    away = (frames.step >= 11) & (frames.step <= 30)
    np.testing.assert_array_equal(frames.human_visible[:, 0], ~away)
    assert frames.human_visible[:, 1:].all()
    assert not frames.has_prediction[away, 0].any()
    track = np.isfinite(frames.human_track[frames.step == 31][0, :, 0, 0])
    assert track[-1] and not track[-21:-1].any()  # the steps 11..30 left out


def test_a_replayed_scene_is_drawn_around_the_route(shown):
    """With a route margin (replayed scenes), the extent is the robot's route (start, path,
    goal) grown by it, and only the humans present and in the extent (grown by their radius)
    are drawn, tracked and predicted; without one, the whole trial and the workspace."""
    data, config, study, whole = shown
    margin = -1.0  # a box inside the route's (it spans the workspace): some humans are cut
    frames = frames_of(data, config, study, EVERY, margin)
    end = _end(data)
    world = data.record.control.world
    route = np.concatenate(
        [data.scene.robot_position[None], world.robot_position[:end], data.scene.robot_goal[None]]
    )
    np.testing.assert_allclose(
        frames.extent, [*(route.min(axis=0) - margin), *(route.max(axis=0) + margin)], rtol=1e-6
    )
    assert not frames.draw_workspace and whole.draw_workspace
    reach = float(np.max(study.sim.human_radius))
    low, high = np.array(frames.extent[:2]) - reach, np.array(frames.extent[2:]) + reach
    inside = np.all((frames.human_position >= low) & (frames.human_position <= high), axis=-1)
    np.testing.assert_array_equal(frames.human_visible, inside & whole.human_visible)
    assert frames.human_visible.any() and not frames.human_visible.all()  # some are cut
    assert not frames.has_prediction[~frames.human_visible].any()
    track = frames.human_track[np.isfinite(frames.human_track[..., 0])]
    assert np.all((track >= low) & (track <= high))
    # the whole trial: everything shown, the workspace included
    x_min, y_min, x_max, y_max = whole.extent
    width, height = whole.workspace
    assert x_min <= -0.8 and y_min <= -0.8 and x_max >= width + 0.8 and y_max >= height + 0.8
    shown_humans = whole.human_position[whole.human_visible]
    assert np.all(shown_humans >= [x_min, y_min]) and np.all(shown_humans <= [x_max, y_max])


def test_animation_has_one_image_per_frame(shown, tmp_path, monkeypatch):
    """One GIF image per frame, drawn on the frames' extent, one draw each; no partial file
    left."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    data, config, study, _ = shown
    frames = frames_of(data, config, study, 4 * EVERY, 0.4)
    limits, draws = [], []
    artists, draw = plots._animation_artists, FigureCanvasAgg.draw

    def spy(axis, frames):
        limits.append((*axis.get_xlim(), *axis.get_ylim()))
        return artists(axis, frames)

    def counted(canvas, *args, **kwargs):
        draws.append(1)
        return draw(canvas, *args, **kwargs)

    monkeypatch.setattr(plots, "_animation_artists", spy)
    monkeypatch.setattr(FigureCanvasAgg, "draw", counted)
    out = tmp_path / "trial.gif"
    plots.trial_animation(frames, out, fps=20, size=(2.4, 2.8), dpi=40)
    x_min, y_min, x_max, y_max = frames.extent
    np.testing.assert_allclose(limits, [(x_min, x_max, y_min, y_max)])
    assert len(draws) == len(frames.time)
    with Image.open(out) as image:
        assert image.n_frames == len(frames.time)
    assert not [p for p in tmp_path.iterdir() if p.name != "trial.gif"]  # no partial file left


def _leaves_equal(a, b) -> bool:
    pairs = zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True)
    return all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in pairs)


def test_sgan_crowd_setup_is_the_runs():
    """sgan-crowd: the trial's crowd model and its parameters, as crowdjax.request builds them
    (S-GAN-1 of the study's checkpoint, initialised from the seed) and a model past."""
    from crowdjax.data.replay import PAST_FRAMES
    from crowdjax.profiles import get_profile
    from crowdjax.request import crowd_setup

    request = Request(conditions=["sgan-crowd"], predictors=["cv"], seed=3, smoke=True)
    _, _, config, study = trial_setup(request)
    _, params, _ = crowd_setup(get_profile("crowdjax"), ["sgan-crowd"], None, 3)
    assert config.crowd is not None and config.world.past_frames == PAST_FRAMES
    assert _leaves_equal(study.sim.crowd, params)
    assert study.scenario.replay is None
    plain_request = Request(conditions=["cooperative"], predictors=["cv"], smoke=True)
    _, _, plain, plain_study = trial_setup(plain_request)
    assert plain.crowd is None and plain_study.sim.crowd is None


def test_replay_setup_is_the_runs(data_dir):
    """replay-<scene>: the scene's windows in the study parameters, the world widened to its
    slots, and S-GAN with the scene's leave-one-out checkpoint unless one is given."""
    from crowdjax.predict import load_params
    from crowdjax.profiles import get_profile
    from crowdjax.request import build_predictor

    profile = get_profile("crowdjax")
    request = Request(conditions=["replay-zara1"], seed=0, smoke=True, data_dir=str(data_dir))
    _, _, config, study = trial_setup(request.replace(predictors=["cv"]))
    _, slots, frames, _ = study.scenario.replay.positions.shape
    assert config.world.max_humans == slots and config.world.replay_length == frames
    root = Path(__file__).resolve().parents[1] / "checkpoints"
    _, params, _, _ = trial_setup(request.replace(predictors=["sgan-1"]))
    fair = build_predictor("sgan-1", profile, str(root / "sgan_zara1"))
    assert _leaves_equal(params, load_params(fair, str(root / "sgan_zara1"), None))
    given = str(root / "sgan_eth")
    _, params, _, _ = trial_setup(request.replace(predictors=["sgan-1"], checkpoint=given))
    assert _leaves_equal(
        params, load_params(build_predictor("sgan-1", profile, given), given, None)
    )
    assert not _leaves_equal(params, load_params(fair, str(root / "sgan_zara1"), None))


@pytest.mark.parametrize(
    "arguments, message",
    [
        (["--condition", "nowhere", "--predictor", "cv"], "unknown condition 'nowhere'"),
        (["--condition", "cooperative", "--predictor", "lstm"], "unknown predictor 'lstm'"),
        (["--condition", "cooperative", "--predictor", "cv", "--trial", "-1"], "--trial"),
        (["--condition", "cooperative,aggressive", "--predictor", "cv"], "takes one name"),
        (["--condition", "cooperative", "--predictor", "cv", "--every", "0"], "--every"),
        (["--condition", "cooperative", "--predictor", "cv", "--out", "x.png"], "a .gif or"),
        (["--condition", "cooperative", "--predictor", "cv", "--out", "/proc/no/x.gif"], "cannot"),
        (["--condition", "cooperative", "--predictor", "cv", "--profile", "mine"], "--profile"),
        (["--condition", "replay-eth", "--predictor", "cv", "--data", "/no/eth_ucy"], "not found"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(arguments, message, capsys):
    assert main(["show", *arguments]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and error.startswith("crowdjax show: error:")
    assert message in error


def test_a_replay_without_data_says_where_to_get_it(monkeypatch, capsys):
    monkeypatch.delenv("CROWDJAX_DATA", raising=False)
    assert main(["show", "--condition", "replay-eth", "--predictor", "cv"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "--data DIR" in error and "CROWDJAX_DATA" in error


def test_mp4_without_ffmpeg_suggests_a_gif(monkeypatch, capsys, tmp_path):
    from matplotlib import animation

    monkeypatch.setattr(animation.FFMpegWriter, "isAvailable", classmethod(lambda cls: False))
    arguments = ["--condition", "cooperative", "--predictor", "cv", "--out", f"{tmp_path}/a.mp4"]
    assert main(["show", *arguments]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "ffmpeg" in error and ".gif" in error


def test_show_is_the_stored_runs_trial(shown):
    """Trial 1 of the show is trial 1 of the stored ``crowdjax run --smoke --trials 3``
    (tests/data/smoke_run_trials.csv, seed 0): its Safety, outcome and time to goal."""
    import pandas as pd

    data, config, _, frames = shown
    stored = pd.read_csv(Path(__file__).parent / "data" / "smoke_run_trials.csv")
    row = stored[
        (stored.condition == "cooperative") & (stored.predictor == "cv") & (stored.trial == TRIAL)
    ].iloc[0]
    np.testing.assert_allclose(frames.safety[-1], row.safety, rtol=1e-6)
    assert frames.success[-1] == row.success and bool(data.record.timeout) == row.timeout
    assert frames.collided[-1] == row.collision
    if row.success:
        np.testing.assert_allclose(frames.time[-1], row.time_to_goal, rtol=1e-6)


@pytest.mark.slow
def test_show_is_trial_n_of_run(shown, tmp_path, capsys):
    """The command's trial N is trial N of ``crowdjax run`` (the batch): same Safety, outcome;
    the command prints the path and the outcome."""
    from crowdjax.evaluate import evaluate, stack_weights
    from crowdjax.profiles import get_profile
    from crowdjax.request import build_predictor, study_params

    data, config, study, frames = shown
    profile = get_profile("crowdjax")
    predictor = build_predictor("cv", profile, None)
    metrics = evaluate(
        predictor,
        predictor.init(jax.random.key(0)),
        TRIAL + 1,
        ["cooperative"],
        stack_weights([profile.wiring("cv").weights]),
        config,
        study_params(profile),
        seed=0,
    )
    np.testing.assert_allclose(metrics.safety[0, 0, TRIAL], frames.safety[-1], rtol=1e-6)
    assert bool(metrics.success[0, 0, TRIAL]) == frames.success[-1]
    out = tmp_path / "show.gif"
    arguments = ["--condition", "cooperative", "--predictor", "cv", "--trial", str(TRIAL)]
    assert main(["show", *arguments, "--smoke", "--every", "8", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert str(out) in printed and frames.outcome in printed
    with Image.open(out) as image:
        assert image.n_frames == len(
            np.unique(np.append(np.arange(0, _end(data) + 1, 8), _end(data)))
        )


@pytest.mark.slow
def test_replay_show_is_trial_n_of_run(data_dir, tmp_path, capsys):
    """Trial N of ``crowdjax show`` on a replayed scene is trial N of ``crowdjax run --smoke
    --conditions replay-zara1 --trials 3`` (cv, and sgan-20 with the leave-one-out model
    sgan_zara1): the same Safety and outcome."""
    import pandas as pd

    from crowdjax.show import trial_frames

    out = tmp_path / "run"
    common = ["--smoke", "--data", str(data_dir)]
    run = ["run", "--conditions", "replay-zara1", "--trials", "3", "--predictors", "cv,sgan-20"]
    assert main([*run, *common, "--out", str(out)]) == 0
    trials = pd.read_csv(out / "trials.csv")
    for _, row in trials[trials.trial == 2].iterrows():
        request = Request(
            conditions=["replay-zara1"],
            predictors=[row.predictor],
            smoke=True,
            data_dir=str(data_dir),
        )
        frames = trial_frames(request, 2, every=8)
        np.testing.assert_allclose(frames.safety[-1], row.safety, rtol=1e-5)
        assert frames.success[-1] == row.success and frames.collided[-1] == row.collision
        assert (frames.outcome.split()[0] == "timeout") == row.timeout
        if row.success:
            np.testing.assert_allclose(frames.time[-1], row.time_to_goal, rtol=1e-6)
    capsys.readouterr()
    gif = tmp_path / "show.gif"
    show = ["show", "--condition", "replay-zara1", "--predictor", "cv", "--trial", "2"]
    assert main([*show, *common, "--every", "8", "--out", str(gif)]) == 0
    assert str(gif) in capsys.readouterr().out and gif.stat().st_size > 0
