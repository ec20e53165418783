"""End to end: `crowdjax run` and `crowdjax sweep` at smoke size, and their errors."""

import json
from pathlib import Path

import pandas as pd
import pytest

from crowdjax.cli import main
from stored import assert_matches_stored, differences

CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "sgan_eth"
STORED = Path(__file__).parent / "data" / "smoke_run_trials.csv"  # tests/data/README.md
RUN_FILES = [
    "trials.csv",
    "summary.csv",
    "tests.csv",
    "correlations.csv",
    "online_multistep.csv",
    "table_prediction.md",
    "table_navigation.md",
    "online_multistep.png",
    "safety_vs_time.png",
    "error_vs_distance.png",
    "error_vs_navigation.png",
    "scene_snapshot.png",
    "report.md",
]


@pytest.mark.slow  # the whole study of the four predictors at smoke size, from the command
def test_run_writes_every_output(tmp_path):
    out = tmp_path / "study"
    code = main(
        ["run", "--smoke", "--trials", "3", "--checkpoint", str(CHECKPOINT), "--out", str(out)]
    )
    assert code == 0
    for name in RUN_FILES:
        assert (out / name).stat().st_size > 0, name
    trials = pd.read_csv(out / "trials.csv")
    assert len(trials) == 3 * 3 * 4
    assert set(trials.predictor) == {"cv", "cvn", "sgan-1", "sgan-20"}
    for column in [
        "condition",
        "predictor",
        "trial",
        "success",
        "collision",
        "timeout",
        "safety",
        "time_to_goal",
        "path_length",
        "ade",
        "fde",
        "ade_mpc",
        "fde_mpc",
    ]:
        assert column in trials.columns
    assert trials.finite.all()
    tests = pd.read_csv(out / "tests.csv")
    counts = tests.groupby("test").size()
    assert counts["rank"] == 3 * 7 * 6  # conditions x metrics x predictor pairs
    assert counts["mcnemar"] == 3 * 2 * 6  # success and collision
    assert counts["ks"] == 3 * 2 * 6  # Safety and Time to goal
    rank = tests[tests.test == "rank"]
    scored = rank.mannwhitney_p.notna()  # ade_full: no full history inside the window here
    assert scored.sum() == 3 * 6 * 6 and rank.mannwhitney_p_holm[scored].notna().all()
    assert (rank.mannwhitney_p_holm[scored] >= rank.mannwhitney_p[scored] - 1e-12).all()
    report = (out / "report.md").read_text()
    assert "H1" in report and "H2" in report and "H3" in report
    assert "![safety vs time](safety_vs_time.png)" in report
    assert "| `world.num_steps` | 300 | 490 |" in report  # the profile differences table
    assert report.count(" (the profile's committed setting)\n") == 4  # each predictor's weights
    # What the study computes is what the stored run of this command computed (tests/data):
    # outcomes exactly, floats within cross-machine rounding (tests/stored.py).
    assert_matches_stored(trials, pd.read_csv(STORED))


def test_stored_comparison_tolerates_rounding_only():
    """The comparison passes the cross-machine rounding measured (1.8e-6 relative) and fails
    a change of one outcome or of one metric by 1e-3 relative."""
    stored = pd.read_csv(STORED)
    rounded = stored.copy()
    floats = rounded.select_dtypes("float").columns
    rounded[floats] = rounded[floats] * (1 + 1.8e-6)
    assert differences(rounded, stored) == []
    changed = stored.copy()
    changed.loc[5, "safety"] *= 1 + 1e-3
    assert [line.split(":")[0] for line in differences(changed, stored)] == ["safety"]
    flipped = stored.copy()
    flipped.loc[7, "success"] = not flipped.loc[7, "success"]
    assert [line.split(":")[0] for line in differences(flipped, stored)] == ["success"]
    undefined = stored.copy()
    undefined.loc[0, "time_to_goal"] = 7.0  # a time to goal where the stored trial had none
    assert [line.split(":")[0] for line in differences(undefined, stored)] == ["time_to_goal"]


@pytest.mark.slow  # two cv runs of the command
def test_a_changed_seed_or_weight_fails_the_stored_comparison(tmp_path):
    """A real change of the study (another seed, another weight) is not taken for rounding:
    the cv rows of the same smoke command, rerun with ``--seed 1`` or with a different danger
    weight, fail the comparison with the stored run."""
    stored = pd.read_csv(STORED)
    stored = stored[stored.predictor == "cv"].reset_index(drop=True)
    changes = {"seed": ["--seed", "1"], "weights": ["--weights", "1,512,0.1,0"]}
    for name, change in changes.items():
        out = tmp_path / name
        command = ["run", "--smoke", "--trials", "3", "--predictors", "cv", "--out", str(out)]
        assert main(command + change) == 0
        trials = pd.read_csv(out / "trials.csv")
        found = {line.split(":")[0] for line in differences(trials, stored)}
        assert found & {"safety", "path_length", "ade"}, (name, found)


@pytest.mark.slow  # two runs of the command
def test_same_seed_same_tables(tmp_path):
    for name in ("a", "b"):
        assert (
            main(
                [
                    "run",
                    "--smoke",
                    "--trials",
                    "2",
                    "--predictors",
                    "cvn",
                    "--conditions",
                    "distracted",
                    "--out",
                    str(tmp_path / name),
                ]
            )
            == 0
        )
    for file in ("trials.csv", "summary.csv"):
        assert (tmp_path / "a" / file).read_text() == (tmp_path / "b" / file).read_text()


@pytest.mark.slow  # a sweep from the command
def test_sweep_writes_pareto_and_choice(tmp_path):
    out = tmp_path / "sweep"
    code = main(
        [
            "sweep",
            "--smoke",
            "--trials",
            "2",
            "--predictors",
            "cv",
            "--conditions",
            "cooperative,aggressive",
            "--danger",
            "0.5,4",
            "--personal-space",
            "0",
            "--consistency",
            "0,1",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    sweep = pd.read_csv(out / "sweep.csv")
    assert len(sweep) == 2 * 4  # conditions x settings
    assert sweep.groupby("condition").pareto.any().all()
    assert sweep.chosen.sum() == 2  # one setting, marked in both conditions
    chosen = json.loads((out / "chosen_weights.json").read_text())["chosen"]
    assert set(chosen) == {"cv"} and chosen["cv"]["danger"] in (0.5, 4.0)
    assert (out / "pareto.png").stat().st_size > 10_000


def test_a_setting_that_never_arrives_does_not_set_the_collision_bar():
    """A setting that stands still (no success, no collision) must not make every moving
    setting ineligible: the collision bar is the lowest among the successful settings."""
    from crowdjax.sweep import choose_setting, rank_settings

    rows = [
        ("still", 0.0, 0.0, 2.0, 20.0),
        ("bold", 0.95, 0.45, 0.2, 7.0),
        ("careful", 0.95, 0.30, 0.3, 6.5),
        ("reckless", 0.80, 0.10, 0.4, 9.0),
    ]
    frame = pd.DataFrame(
        [
            dict(condition=c, weights=w, success_rate=s, collision_rate=k, safety=v, time_to_goal=t)
            for c in ("cooperative", "aggressive")
            for w, s, k, v, t in rows
        ]
    )
    assert list(rank_settings(frame, 20).index) == ["careful"]
    # with more trials a 0.15 gap stays resolvable; with one trial per condition it is not
    assert list(rank_settings(frame, 1).index) == ["careful", "bold"]
    assert choose_setting(frame, 20).name == "careful"


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--predictors", "lstm"], "unknown predictor 'lstm'"),
        (["--conditions", "crowded"], "unknown condition 'crowded'"),
        (["--predictors", "sgan-20", "--checkpoint", "/nowhere"], "checkpoint not found"),
        (["--trials", "0"], "--trials"),
    ],
)
def test_run_errors_are_one_line(tmp_path, capsys, argv, message):
    code = main(["run", "--smoke", "--out", str(tmp_path)] + argv)
    assert code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0], error


@pytest.mark.slow  # a training on the real eth split (the default model's steps compile)
def test_train_command_writes_a_loadable_checkpoint_and_curves(data_dir, tmp_path):
    """The predictor built from the command's folder carries the weights training wrote: every
    leaf equal to the best generator of the saved training state and of generator.msgpack."""
    import numpy as np
    from flax import serialization, traverse_util

    from crowdjax.predict import get_predictor, load_params
    from crowdjax.predict.sgan import checkpoint as ckpt

    out = tmp_path / "sgan_eth"
    argv = ["train", "--scene", "eth", "--data", str(data_dir), "--out", str(out), "--smoke"]
    assert main([*argv, "--no-progress"]) == 0
    assert (out / "curves.png").stat().st_size > 5_000
    predictor = get_predictor("sgan-20", checkpoint=str(out))
    assert predictor.num_samples == 20
    loaded = traverse_util.flatten_dict(serialization.to_state_dict(load_params(predictor, str(out), None)))
    written = {
        "generator.msgpack": ckpt.read_msgpack(out / ckpt.GENERATOR_FILE),
        "train_state.msgpack best_generator": ckpt.read_msgpack(out / ckpt.TRAIN_STATE_FILE)[
            "best_generator"
        ],
    }
    for name, tree in written.items():
        flat = traverse_util.flatten_dict(tree)
        assert sorted(flat) == sorted(loaded), name
        for path, value in flat.items():
            np.testing.assert_array_equal(loaded[path], value, err_msg=f"{name}: {path}")


def test_report_reading_survives_conditions_where_nobody_arrives():
    from crowdjax.report import _best_per_condition

    summary = pd.DataFrame(
        {
            "condition": ["cooperative", "cooperative", "aggressive", "aggressive"],
            "predictor": ["cv", "cvn", "cv", "cvn"],
            "safety": [0.2, 0.3, 0.5, 0.4],
            "time_to_goal": [float("nan"), float("nan"), 8.0, 7.5],
        }
    )
    lines = _best_per_condition(summary)
    assert lines == [
        "cooperative: Safety cvn (0.30 m), no trial reached the goal",
        "aggressive: Safety cv (0.50 m), Time cvn (7.50 s)",
    ]


def test_default_checkpoint_is_found_from_any_directory(tmp_path, monkeypatch):
    from crowdjax.request import default_checkpoint

    monkeypatch.chdir(tmp_path)
    assert Path(default_checkpoint()) == CHECKPOINT


def test_default_checkpoint_prefers_the_packaged_model_and_names_what_is_missing(
    tmp_path, monkeypatch
):
    import importlib.resources

    from crowdjax.request import default_checkpoint

    package = tmp_path / "site-packages" / "crowdjax"
    monkeypatch.setattr(importlib.resources, "files", lambda name: package)
    with pytest.raises(FileNotFoundError, match=r"sgan_eth .*generator\.msgpack.*--checkpoint"):
        default_checkpoint()
    (package / "models" / "sgan_eth").mkdir(parents=True)  # as an installed wheel holds it
    (tmp_path / "site-packages" / "checkpoints" / "sgan_eth").mkdir(parents=True)
    assert Path(default_checkpoint()) == package / "models" / "sgan_eth"


@pytest.mark.slow  # two runs of the command (and one refused)
def test_a_results_folder_is_never_mixed(tmp_path, capsys):
    out = tmp_path / "study"
    argv = ["run", "--smoke", "--trials", "1", "--predictors", "cv", "--conditions", "aggressive"]
    assert main([*argv, "--out", str(out)]) == 0
    before = (out / "trials.csv").read_bytes()
    capsys.readouterr()
    # A second run into the same folder is refused before any work, the results untouched.
    assert main([*argv, "--seed", "5", "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and "already holds results" in error[0], error
    assert (out / "trials.csv").read_bytes() == before
    # --overwrite replaces the folder as a whole; no partial folder is left beside it.
    assert main([*argv, "--seed", "5", "--out", str(out), "--overwrite"]) == 0
    assert (out / "trials.csv").read_bytes() != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["study"]


@pytest.mark.slow  # three runs of the study, one trial per chunk
def test_an_interrupted_run_resumes_from_its_finished_chunks(tmp_path):
    """A run stopped after its first chunk keeps that chunk; the rerun reuses it and ends with
    the tables of an uninterrupted run."""
    from crowdjax.io import chunks_folder
    from crowdjax.request import Request
    from crowdjax.study import run_study

    request = dict(
        conditions=["aggressive", "distracted"],
        predictors=["cv"],
        num_trials=5,
        smoke=True,
        memory_budget_bytes=1,  # one trial per chunk
    )

    class Stop(Exception):
        pass

    def stop_after_two(name, done, total):  # trials of both conditions: 2 per chunk
        assert total == 10
        if done >= 4:
            raise Stop

    out = tmp_path / "study"
    with pytest.raises(Stop):
        run_study(Request(out, progress=stop_after_two, **request))
    assert not out.exists()  # nothing half-written
    kept = sorted(p.name for p in chunks_folder(out).rglob("*.npz"))
    assert kept == ["0.npz", "1.npz"]

    files = sorted(chunks_folder(out).rglob("*.npz"))
    written = [f.stat().st_mtime_ns for f in files]
    reused = []

    def check_reuse(name, done, total):
        if done == 4:  # the two kept chunks were loaded, not computed and written again
            reused.append([f.stat().st_mtime_ns for f in files] == written)

    run_study(Request(out, progress=check_reuse, **request))
    # done = 4 twice: the two chunks loaded, then the third one's program compiled
    assert reused == [True, True]
    assert not chunks_folder(out).exists()  # removed once the study is complete
    run_study(Request(tmp_path / "whole", **request))
    for name in ("trials.csv", "summary.csv", "tests.csv"):
        assert (out / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name


def test_a_repeated_grid_value_or_dial_level_is_refused():
    """The same setting twice would run the same trials twice and pool them as more trials."""
    from crowdjax.config import MpcWeights
    from crowdjax.dial import check_levels
    from crowdjax.sweep import weight_grid

    assert len(weight_grid(dict(danger=(16.0, 64.0), goal=(1.0,)), MpcWeights())) == 2
    with pytest.raises(ValueError, match="'danger' repeat"):
        weight_grid(dict(danger=(16.0, 16.0)), MpcWeights())
    assert check_levels([0, 0.5, 1]) == (0.0, 0.5, 1.0)
    with pytest.raises(ValueError, match="twice"):
        check_levels([0, 0.0, 1])
