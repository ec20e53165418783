"""Every bad input to the ``crowdjax`` command: one row per case, so the list only grows.

Each row must end with exit code 2, exactly one line on stderr naming the option or file (and
line), and no work started: the library entry points that compute (trials, training steps,
evaluations, conversions) fail the test if they are reached, and no output folder appears.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from crowdjax import cli

REPO = Path(__file__).resolve().parents[1]
TRAIN = ["train", "--scene", "eth", "--no-progress"]
GOOD_LINES = "0 1 1.0 2.0\n0 2 3.0 4.0\n10 1 1.1 2.0\n10 2 3.1 4.0\n"

# (arguments, text the one stderr line must contain). In the arguments {out} is a fresh folder
# that must not appear, {file} an existing file, {folder} an existing folder, {data} a folder
# with a bad data file (see bad_data), {missing} a path that does not exist, {released_weights}
# a weights file of the released profile, {trained} a folder holding a model.
CASES = [
    # MPC weights and grid values: finite, >= 0
    (["run", "--weights", "nan,1,0,1", "--out", "{out}"], "--weights"),
    (["run", "--weights", "inf,1,0,1", "--out", "{out}"], "--weights"),
    (["run", "--weights=-1,1,0,1", "--out", "{out}"], "--weights"),
    (["run", "--weights", "1,1,0", "--out", "{out}"], "--weights"),
    (["sweep", "--danger", "nan", "--out", "{out}"], "--danger"),
    (["sweep", "--personal-space=-1", "--out", "{out}"], "--personal-space"),
    (["sweep", "--consistency", ",", "--out", "{out}"], "--consistency"),
    (["sweep", "--grid", "danger=", "--out", "{out}"], "--grid"),
    (["sweep", "--grid", "q_goal=1,inf", "--out", "{out}"], "--grid"),
    # empty or unknown names
    (["run", "--conditions", ",", "--out", "{out}"], "--conditions"),
    (["run", "--conditions", "crowded", "--out", "{out}"], "--conditions"),
    (["run", "--conditions", "aggressive,aggressive", "--out", "{out}"], "--conditions"),
    (["run", "--predictors", "lstm", "--out", "{out}"], "--predictors"),
    (["sweep", "--predictors", ",", "--out", "{out}"], "--predictors"),
    (["run", "--profile", "paper", "--out", "{out}"], "--profile"),
    (["offline", "--scenes", ",", "--out", "{out}"], "--scenes"),
    (["offline", "--scenes", "mars", "--out", "{out}"], "--scenes"),
    (["offline", "--predictors", "sgan-3", "--out", "{out}"], "--predictors"),
    (["evaluate-sgan", "--scenes", ","], "--scenes"),
    (["evaluate-sgan", "--split", "dev"], "--split"),
    (["frobnicate"], "frobnicate"),
    # sizes and seeds
    (["offline", "--batch-size", "-3", "--out", "{out}"], "--batch-size"),
    (["offline", "--batch-size", "0", "--out", "{out}"], "--batch-size"),
    (["offline", "--batch-size", "1.5", "--out", "{out}"], "--batch-size"),
    (["offline", "--pred-len", "0", "--out", "{out}"], "--pred-len"),
    (["run", "--seed", "-1", "--out", "{out}"], "--seed"),
    (["run", "--seed", "99999999999999999999", "--out", "{out}"], "--seed"),
    (["sweep", "--seed", "4294967296", "--out", "{out}"], "--seed"),
    (["sweep", "--confirm-seed", "-1", "--out", "{out}"], "--confirm-seed"),
    (["offline", "--seed", "x", "--out", "{out}"], "--seed"),
    (["evaluate-sgan", "--seed", "-1"], "--seed"),
    (["sweep", "--danger", "16,16", "--out", "{out}"], "--danger"),
    (["sweep", "--grid", "goal=1,1.0", "--out", "{out}"], "--grid"),
    (["dial", "--levels", "0,0,1", "--out", "{out}"], "--levels"),
    (["run", "--trials", "0", "--out", "{out}"], "--trials"),
    (["sweep", "--trials", "-5", "--out", "{out}"], "--trials"),
    (["run", "--trials", "ten", "--out", "{out}"], "--trials"),
    # training options
    ([*TRAIN, "--out", "{out}", "--epochs", "0"], "--epochs"),
    ([*TRAIN, "--out", "{out}", "--max-minutes", "-1"], "--max-minutes"),
    ([*TRAIN, "--out", "{out}", "--max-minutes", "0"], "--max-minutes"),
    ([*TRAIN, "--out", "{out}", "--max-minutes", "nan"], "--max-minutes"),
    ([*TRAIN, "--out", "{out}", "--batch-size", "0"], "--batch-size"),
    ([*TRAIN, "--out", "{out}", "--seed", "-1"], "--seed"),
    ([*TRAIN, "--out", "{out}", "--g-lr", "inf"], "--g-lr"),
    ([*TRAIN, "--out", "{out}", "--save-every-seconds", "61"], "--save-every-seconds"),
    ([*TRAIN, "--out", "{out}", "--save-every-seconds", "0"], "--save-every-seconds"),
    (["train", "--scene", "mars", "--out", "{out}"], "--scene"),
    (["train", "--scene", "eth"], "--out"),
    # output paths
    (["run", "--out", "{file}"], "--out"),
    (["sweep", "--out", "{file}"], "--out"),
    (["offline", "--out", "{file}"], "--out"),
    (["offline", "--out", "{file}/inside"], "--out"),
    ([*TRAIN, "--out", "{file}"], "--out"),
    (["import-sgan", "{missing}.pt", "--out", "{out}"], "missing.pt"),
    (["import-sgan", "{file}", "--out", "{file}"], "--out"),
    (["import-sgan", "{file}", "--out", "{trained}"], "--overwrite"),  # a model of its own
    (["evaluate-sgan", "--json", "{folder}"], "--json"),
    (["run", "--weights-file", "{missing}.json", "--out", "{out}"], "--weights-file"),
    (["run", "--weights-file", "{released_weights}", "--out", "{out}"], "--profile released"),
    # data: found by the library, before any step is compiled
    ([*TRAIN, "--data", "{missing}", "--out", "{out}"], "missing"),
    (["offline", "--data", "{missing}", "--out", "{out}"], "missing"),  # and no --out made
    ([*TRAIN, "--data", "{data}/binary", "--out", "{out}"], "biwi_eth_train.txt:2: not a text"),
    ([*TRAIN, "--data", "{data}/gap", "--out", "{out}"], "biwi_eth_train.txt:5: 2 missing"),
    ([*TRAIN, "--data", "{data}/grid", "--out", "{out}"], "biwi_eth_train.txt:3: frame 15"),
    (["evaluate-sgan", "--data", "{missing}"], "missing"),
    (["evaluate-sgan", "--data", "{data}/gap", "--scenes", "eth", "--split", "train"], ":5:"),
    # replay conditions need the ETH/UCY test recordings of their scene
    (["run", "--conditions", "replay-eth", "--out", "{out}"], "CROWDJAX_DATA"),
    (["run", "--conditions", "replay-eth", "--data", "{missing}", "--out", "{out}"], "missing"),
    (["sweep", "--conditions", "replay-hotel", "--data", "{data}/gap", "--out", "{out}"], "hotel"),
    (
        ["show", "--condition", "replay-hotel", "--predictor", "cv", "--data", "{data}/gap"],
        "--condition replay-hotel: ",
    ),
    # plugins: one line naming the plugin, before any work
    (["run", "--plugin", "no_such_plugin_module", "--out", "{out}"], "plugin no_such_plugin_"),
    (["plugins", "--plugin", "{scenes}/broken_plugin.py"], "ZeroDivisionError"),
    (["run", "--plugin", "{scenes}/twice_plugin.py", "--out", "{out}"], "registered twice"),
    (["run", "--plugin", "{missing}.py", "--out", "{out}"], "missing.py"),
    (["run", "--controller", "pid", "--out", "{out}"], "--controller"),
    (["run", "--profile", "mine", "--out", "{out}"], "--profile"),
    (["run", "--baseline", "sgan-1", "--predictors", "cv,cvn", "--out", "{out}"], "--baseline"),
    # weights files: the file, the predictor and the field, as --weights would refuse them
    (["run", "--weights", "-1,1,0,1", "--out", "{out}"], "--weights"),
    (["run", "--weights-file", "{scenes}/nan.json", "--out", "{out}"], "cv, goal: nan must be"),
    (["run", "--weights-file", "{scenes}/inf.json", "--out", "{out}"], "danger: inf must be"),
    (["run", "--weights-file", "{scenes}/negative.json", "--out", "{out}"], "goal: -1 must be"),
    (["run", "--weights-file", "{scenes}/list.json", "--out", "{out}"], 'expected {"chosen"'),
    (["run", "--weights-file", "{scenes}/text.json", "--out", "{out}"], "'abc' is not a number"),
    (["run", "--weights-file", "{scenes}/who.json", "--out", "{out}"], "predictor lstm: unknown"),
    (["run", "--weights-file", "{scenes}/field.json", "--out", "{out}"], "unknown weight 'q_goal'"),
    # scene files: the file and the line
    (["run", "--scenes", "{missing}.csv", "--out", "{out}"], "--scenes"),
    (["run", "--scenes", "{scenes}/columns.csv", "--out", "{out}"], "columns.csv:1: missing"),
    (["run", "--scenes", "{scenes}/behaviour.csv", "--out", "{out}"], "behaviour.csv:3: unknown"),
    (["run", "--scenes", "{scenes}/nan.csv", "--out", "{out}"], "nan.csv:2: start_x"),
    (["run", "--scenes", "{scenes}/robotless.csv", "--out", "{out}"], "robotless.csv:4: episode"),
    (["sweep", "--scenes", "{scenes}/overlap.csv", "--out", "{out}"], "overlap.csv:3: episode"),
    (["dial", "--scenes", "{scenes}/twice.csv", "--out", "{out}"], "twice.csv:3: episode"),
    (["run", "--scenes", "{scenes}/radii.csv", "--out", "{out}"], "radii.csv:4: radius"),
    (["run", "--scenes", "{scenes}/speed.csv", "--out", "{out}"], "speed.csv:3: preferred_speed"),
    (["dial", "--scenes", "{scenes}/reactive.csv", "--out", "{out}"], "reactive.csv: the dial"),
    (["show", "--scenes", "{scenes}/reactive.csv", "--predictor", "cv", "--episode", "z"], "'z'"),
    (["show", "--condition", "cooperative", "--predictor", "cv", "--episode", "a"], "--scenes"),
]

HEADER = "episode,agent,start_x,start_y,goal_x,goal_y,preferred_speed"
SCENE_FILES = {  # bad scene files (the line the error must name is in CASES)
    "columns.csv": "episode,agent,start_x,start_y,goal_x,preferred_speed\n",
    "behaviour.csv": f"{HEADER},behaviour\na,0,0,0,3,3,0.8,\na,1,3,3,0,0,0.8,dancing\n",
    "nan.csv": f"{HEADER}\na,0,nan,0,3,3,0.8\n",
    "robotless.csv": f"{HEADER}\na,0,0,0,3,3,0.8\na,1,3,3,0,0,0.8\nb,1,3,3,0,0,0.8\n",
    "overlap.csv": f"{HEADER}\na,0,0,0,3,3,0.8\na,1,0.2,0.1,0,0,0.8\n",
    "twice.csv": f"{HEADER}\na,0,0,0,3,3,0.8\na,0,3,3,0,0,0.8\n",
    "radii.csv": f"{HEADER},radius\na,0,0,0,3,3,0.8,\na,1,3,3,0,0,0.8,0.2\na,2,3,0,0,3,0.8,0.3\n",
    "speed.csv": f"{HEADER}\na,0,0,0,3,3,0.8\na,1,3,3,0,0,0\n",
    "reactive.csv": f"{HEADER}\na,0,0,0,3,3,0.8\na,1,3,3,0,0,0.8\n",
    "nan.json": '{"chosen": {"cv": {"goal": NaN}}}',
    "inf.json": '{"chosen": {"cv": {"danger": Infinity}}}',
    "negative.json": '{"chosen": {"cv": {"goal": -1}}}',
    "list.json": '{"chosen": [1, 2]}',
    "text.json": '{"chosen": {"cv": {"goal": "abc"}}}',
    "who.json": '{"chosen": {"lstm": {"goal": 1}}}',
    "field.json": '{"chosen": {"cv": {"q_goal": 1}}}',
    "broken_plugin.py": "1 / 0\n",
    "twice_plugin.py": (
        "from crowdjax.predict import register\n\n@register('cv')\ndef mine():\n    pass\n"
    ),
}


def _bad_split(root: Path, name: str, content: bytes) -> None:
    for split in ("train", "val", "test"):
        folder = root / name / "eth" / split
        folder.mkdir(parents=True)
        (folder / f"biwi_eth_{split}.txt").write_bytes(
            content if split == "train" else GOOD_LINES.encode()
        )


@pytest.fixture
def paths(tmp_path) -> dict:
    (tmp_path / "file.txt").write_text("not a folder\n")
    (tmp_path / "folder").mkdir()
    data = tmp_path / "data"
    _bad_split(data, "binary", GOOD_LINES.encode()[:12] + b"\x89PNG\x00\xff\n")
    _bad_split(data, "gap", (GOOD_LINES + "40 2 3.4 4.0\n").encode())
    _bad_split(data, "grid", b"0 1 1.0 2.0\n10 1 1.1 2.0\n15 1 1.2 2.0\n")
    released = tmp_path / "chosen_weights.json"  # a sweep's choice under the released profile
    released.write_text('{"profile": "released", "chosen": {"cv": {"q_obs": 1.0}}}')
    trained = tmp_path / "trained"
    trained.mkdir()
    (trained / "generator.msgpack").write_bytes(b"a model trained here")
    scenes = tmp_path / "scenes"
    scenes.mkdir()
    for name, text in SCENE_FILES.items():
        (scenes / name).write_text(text)
    return {
        "scenes": str(scenes),
        "trained": str(trained),
        "released_weights": str(released),
        "out": str(tmp_path / "out"),
        "file": str(tmp_path / "file.txt"),
        "folder": str(tmp_path / "folder"),
        "data": str(data),
        "missing": str(tmp_path / "missing"),
    }


@pytest.fixture
def no_work(monkeypatch):
    """Every entry point that computes fails the test when reached."""
    import crowdjax.dial
    import crowdjax.offline
    import crowdjax.predict.sgan.evaluate
    import crowdjax.predict.sgan.torch_import
    import crowdjax.predict.sgan.train
    import crowdjax.study
    import crowdjax.sweep

    def started(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    for module, name in [
        (crowdjax.study, "run_study"),
        (crowdjax.sweep, "run_sweep"),
        (crowdjax.dial, "run_dial"),
        (crowdjax.offline, "run_offline"),
        (crowdjax.predict.sgan.train, "make_steps"),  # train_and_evaluate reads the data first
        (crowdjax.predict.sgan.evaluate, "get_predictor"),  # evaluate_all reads the data first
        (crowdjax.predict.sgan.evaluate, "training_summary"),
        (crowdjax.predict.sgan.torch_import, "convert_checkpoint"),
    ]:
        monkeypatch.setattr(module, name, started)


@pytest.mark.parametrize(
    "arguments, expected", CASES, ids=[" ".join(arguments) for arguments, _ in CASES]
)
def test_bad_input_is_one_line_exit_2_before_any_work(
    arguments, expected, paths, no_work, capsys, monkeypatch
):
    monkeypatch.delenv("CROWDJAX_DATA", raising=False)
    arguments = [a.format(**paths) for a in arguments]
    status = cli.main(arguments)  # returns the status, parse errors included
    captured = capsys.readouterr()
    lines = captured.err.splitlines()
    assert status == 2, captured
    assert len(lines) == 1, captured.err
    assert lines[0].startswith("crowdjax"), lines
    assert expected in lines[0], lines[0]
    assert "Traceback" not in captured.err
    assert not Path(paths["out"]).exists()


def test_evaluate_module_is_the_crowdjax_command(paths, no_work, capsys):
    """``python -m crowdjax.cli.evaluate_sgan`` has the same handling (it is the same)."""
    from crowdjax.cli import evaluate_sgan as evaluate

    for arguments, expected in [
        (["--scenes", ","], "--scenes"),
        (["--data", paths["missing"]], "missing"),
    ]:
        status = evaluate.main(arguments)
        lines = capsys.readouterr().err.splitlines()
        assert status == 2 and len(lines) == 1 and expected in lines[0], lines
        assert lines[0].startswith("crowdjax evaluate-sgan: error:")


@pytest.mark.slow  # two processes, each importing JAX
@pytest.mark.parametrize(
    "command",
    [
        ["-m", "crowdjax.cli", "run", "--seed", "-1"],
        ["-m", "crowdjax.cli.evaluate_sgan", "--seed", "-1"],
    ],
)
def test_the_installed_entry_points_exit_2_with_one_line(command, tmp_path):
    done = subprocess.run(
        [sys.executable, *command], cwd=tmp_path, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 2, done.stderr
    assert len(done.stderr.splitlines()) == 1 and "--seed" in done.stderr
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "arguments",
    [["run", "--trials", "1", "--out", "{out}"], ["sweep", "--danger", "0,1", "--out", "{out}"]],
)
def test_the_no_work_guard_catches_good_input(arguments, paths, no_work):
    """The guard of the table is live: good input reaches the library."""
    with pytest.raises(AssertionError, match="work started"):
        cli.main([a.format(**paths) for a in arguments])


def test_a_weights_file_fills_the_fields_it_leaves_out_from_the_profile(tmp_path):
    """A weights file naming some fields keeps the profile's weights for the others (not the
    code's defaults)."""
    import json

    from crowdjax.profiles import get_profile
    from crowdjax.request import load_weights_file

    profile = get_profile("crowdjax")
    committed = profile.wiring("cvn").weights
    assert float(committed.danger) != 1.0  # the committed danger is not the code's default
    path = tmp_path / "partial_weights.json"
    path.write_text(json.dumps({"chosen": {"cvn": {"goal": 2.0}}}))
    weights = load_weights_file(path, profile)["cvn"]
    assert float(weights.goal) == 2.0 and float(weights.danger) == float(committed.danger)


def test_processes_without_a_coordinator_is_an_error(monkeypatch):
    monkeypatch.delenv("CROWDJAX_COORDINATOR", raising=False)
    monkeypatch.setenv("CROWDJAX_NUM_PROCESSES", "2")
    with pytest.raises(ValueError, match="CROWDJAX_NUM_PROCESSES is set but CROWDJAX_COORDINATOR"):
        cli.start_distributed()


def test_an_output_another_command_writes_is_refused_before_any_work(tmp_path):
    """Two commands into one --out at once: the second is refused (a lock beside the folder,
    held by the first until it ends)."""
    out = tmp_path / "sweep"
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from crowdjax.io import lock_output; "
         f"lock_output(__import__('pathlib').Path({str(out)!r})); print('locked', flush=True); "
         "time.sleep(60)"],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "locked"
        from crowdjax.io import check_output_folder

        with pytest.raises(ValueError, match="being written by another crowdjax command"):
            check_output_folder(out, overwrite=False)
    finally:
        holder.kill()
        holder.wait()
    check_output_folder(out, overwrite=False)  # free again once the first has ended


def test_results_follow_the_umask(tmp_path):
    import os

    from crowdjax.io import results_folder

    old = os.umask(0o022)
    try:
        with results_folder(tmp_path / "out", overwrite=False) as partial:
            (partial / "report.md").write_text("x")
    finally:
        os.umask(old)
    assert (tmp_path / "out").stat().st_mode & 0o777 == 0o755


def test_an_output_that_cannot_be_written_is_refused_before_any_work(tmp_path, monkeypatch):
    """A read-only place for --out (root writes through permission bits, so the read-only
    file system is simulated): refused when checked, not after the trials ran."""
    import errno

    import crowdjax.io as study

    def read_only(*args, **kwargs):
        raise OSError(errno.EROFS, "Read-only file system")

    monkeypatch.setattr(study.tempfile, "mkdtemp", read_only)
    with pytest.raises(ValueError, match="cannot write in .*Read-only file system"):
        study.check_output_folder(tmp_path / "out", overwrite=False)
