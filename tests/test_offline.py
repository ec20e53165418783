import jax
import numpy as np
import pandas as pd
import pytest

from crowdjax.cli import main
from crowdjax.data import load_split
from crowdjax.offline import evaluate_windows, make_batch_evaluator


def numpy_cv_ade_fde(windows):
    """Independent few-line constant-velocity ADE/FDE over a list of (20, n, 2) windows."""
    ade, fde = [], []
    for w in windows:
        v = w[7] - w[6]
        prediction = w[7] + np.arange(1, 13)[:, None, None] * v
        error = np.linalg.norm(prediction - w[8:], axis=-1)  # (12, n)
        ade += list(error.mean(axis=0))
        fde += list(error[-1])
    return np.mean(ade), np.mean(fde)


@pytest.fixture(scope="module")
def cv(shared_predictor):
    """CV and one jitted window evaluator for the module (one compilation per batch shape)."""
    predictor = shared_predictor("cv")
    return predictor, make_batch_evaluator(predictor)


@pytest.mark.parametrize("scene", ["eth", "hotel", "zara1"])
def test_cv_matches_independent_numpy_on_real_test_windows(data_dir, cv, scene):
    windows = load_split(data_dir, scene, "test")
    predictor, evaluator = cv
    errors = evaluate_windows(predictor, {}, windows, jax.random.key(0), evaluator=evaluator)
    ade, fde = numpy_cv_ade_fde(windows.windows)
    assert errors.ade_joint.shape == (windows.num_trajectories,)
    np.testing.assert_allclose(float(errors.ade_joint.mean()), ade, rtol=1e-5)
    np.testing.assert_allclose(float(errors.fde_joint.mean()), fde, rtol=1e-5)


def test_evaluate_keeps_window_order(data_dir, cv):
    windows = load_split(data_dir, "eth", "test")
    predictor, evaluator = cv
    errors = evaluate_windows(
        predictor, {}, windows, jax.random.key(0), batch_size=16, evaluator=evaluator
    )
    expected = []
    for w in windows.windows:
        prediction = w[7] + np.arange(1, 13)[:, None, None] * (w[7] - w[6])
        expected += list(np.linalg.norm(prediction - w[8:], axis=-1)[-1])
    np.testing.assert_allclose(errors.fde_joint, expected, rtol=1e-4, atol=1e-5)


@pytest.mark.slow  # the command on two real scenes, CV and CVN
def test_offline_command_writes_table_and_figure(data_dir, tmp_path):
    out = tmp_path / "out"
    code = main(
        [
            "offline",
            "--data",
            str(data_dir),
            "--scenes",
            "eth,hotel",
            "--predictors",
            "cv,cvn",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    table = pd.read_csv(out / "offline.csv")
    assert list(table.columns) == ["scene", "predictor", "protocol", "ade", "fde", "n_trajectories"]
    assert set(table["protocol"]) == {"deterministic", "joint", "per-agent"}
    assert len(table) == 3 * 3  # (eth, hotel, avg) x (cv det, cvn joint, cvn per-agent)
    avg = table[(table.scene == "avg") & (table.predictor == "cv")].iloc[0]
    per_scene = table[(table.scene != "avg") & (table.predictor == "cv")]
    assert avg.ade == pytest.approx(per_scene.ade.mean())
    cvn = table[table.predictor == "cvn"].set_index(["scene", "protocol"])
    assert (cvn.xs("per-agent", level=1).ade <= cvn.xs("joint", level=1).ade + 1e-9).all()
    assert (out / "offline.md").read_text().startswith("# Offline")
    assert (out / "offline_multistep.png").stat().st_size > 10_000


@pytest.mark.slow  # two runs of the command
def test_same_seed_same_table(data_dir, tmp_path):
    for name in ("a", "b"):
        argv = ["offline", "--data", str(data_dir), "--scenes", "eth", "--predictors", "cvn"]
        assert main([*argv, "--out", str(tmp_path / name)]) == 0
    assert (tmp_path / "a" / "offline.csv").read_text() == (
        tmp_path / "b" / "offline.csv"
    ).read_text()


@pytest.mark.parametrize(
    "argv, message",
    [
        (["--scenes", "mars"], "unknown scene 'mars'"),
        (["--predictors", "lstm"], "unknown predictor 'lstm'"),
        (["--predictors", "oracle"], "--predictors"),  # the oracles need a closed loop
        (["--data", "/nonexistent/eth_ucy"], "ETH/UCY directory not found"),
    ],
)
def test_offline_bad_arguments_give_one_line_errors(data_dir, tmp_path, capsys, argv, message):
    base = ["offline", "--data", str(data_dir), "--out", str(tmp_path)]
    code = main(base + argv)
    assert code == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 1 and message in error[0]
