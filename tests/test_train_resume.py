"""S-GAN training loses nothing: saves on a timer, at every new best and on SIGINT/SIGTERM;
a rerun resumes bit-exactly; the best score comes back; a better model is never replaced."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest
from flax import serialization

from crowdjax.predict.sgan import checkpoint as ckpt
from crowdjax.predict.sgan import train
from crowdjax.predict.sgan.model import init_generator

REPO = Path(__file__).resolve().parents[1]
EPOCHS = 12  # of 4 batches (--smoke: 32 train windows in batches of 8)


@pytest.fixture(scope="module")
def scene(tiny_scene) -> Path:
    """The synthetic eth split of conftest.write_tiny_scene (3 people walking straight)."""
    return tiny_scene


def leaves(tree) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def saved_state(workdir: Path) -> dict:
    return serialization.msgpack_restore((workdir / ckpt.TRAIN_STATE_FILE).read_bytes())


def counters(content: dict) -> dict:
    """The counters saved with the state (no clock in them), without the commit (this
    checkout may change while the test runs)."""
    values = json.loads(bytes(content["counters"]).decode())
    values["best_provenance"].pop("commit")
    return values


def saved_meta(workdir: Path) -> dict:
    return json.loads((workdir / ckpt.TRAIN_META_FILE).read_text())


def log_rows(workdir: Path) -> list[dict]:
    """The log without wall-clock fields."""
    rows = train.read_log(workdir / train.LOG_FILE)
    return [{k: v for k, v in row.items() if k != "minutes"} for row in rows]


def assert_same_training(one: Path, two: Path) -> None:
    """Bit-identical best generator, training state, best provenance and log."""
    assert (one / ckpt.GENERATOR_FILE).read_bytes() == (two / ckpt.GENERATOR_FILE).read_bytes()
    first, second = saved_state(one), saved_state(two)
    for key in ("state", "best_generator"):
        for a, b in zip(leaves(first[key]), leaves(second[key]), strict=True):
            np.testing.assert_array_equal(a, b)
    assert counters(first) == counters(second)  # batches, best score and provenance, losses
    provenance = [json.loads((d / ckpt.PROVENANCE_FILE).read_text()) for d in (one, two)]
    for one_provenance in provenance:
        one_provenance.pop("commit")
    assert provenance[0] == provenance[1] == counters(first)["best_provenance"]
    assert log_rows(one) == log_rows(two)


# --- the command, interrupted by SIGINT and by SIGKILL ----------------------------------------


def train_command(scene: Path, out: Path, *extra: str) -> list[str]:
    return [
        sys.executable,
        "-m",
        "crowdjax.cli",
        "train",
        "--scene",
        "eth",
        "--data",
        str(scene),
        "--out",
        str(out),
        "--smoke",
        "--epochs",
        str(EPOCHS),
        "--no-progress",
        *extra,
    ]


@pytest.fixture(scope="module")
def environment() -> dict:
    """CROWDJAX_JAX_CACHE is the session's compilation cache (conftest): later runs skip
    compiling."""
    assert os.environ.get("CROWDJAX_JAX_CACHE")
    return {**os.environ, "JAX_PLATFORMS": "cpu"}


def start(command, environment, log: Path) -> subprocess.Popen:
    with open(log, "w") as stream:
        return subprocess.Popen(command, cwd=REPO, env=environment, stdout=stream, stderr=stream)


def wait_for_save(process, workdir: Path, log: Path, done=lambda meta: True) -> dict:
    """The first saved meta with ``done(meta)``, while the process still runs."""
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"training ended (rc {process.returncode}) first:\n{log.read_text()}")
        path = workdir / ckpt.TRAIN_META_FILE
        if path.exists():
            meta = json.loads(path.read_text())
            if done(meta):
                return meta
        time.sleep(0.01)
    process.kill()
    pytest.fail("no save in 300 s")


@pytest.mark.slow
def test_killed_training_resumes_to_the_uninterrupted_result(scene, environment, tmp_path):
    reference = tmp_path / "reference"
    subprocess.run(
        train_command(scene, reference), cwd=REPO, env=environment, check=True, capture_output=True
    )
    total = EPOCHS * 4
    assert saved_meta(reference)["batches"] == total

    # SIGINT after the first save: the current step ends, the state is saved, exit 130.
    out, log = tmp_path / "interrupted", tmp_path / "first.log"
    process = start(train_command(scene, out), environment, log)
    wait_for_save(process, out, log)
    process.send_signal(signal.SIGINT)
    assert process.wait(timeout=300) == 130, log.read_text()
    message = log.read_text().strip().splitlines()[-1]
    assert message.startswith("crowdjax train: interrupted by SIGINT after batch ")
    assert str(out) in message and "rerun the same command" in message
    meta = saved_meta(out)
    stopped_at = meta["batches"]
    assert 0 < stopped_at < total, "stopped too late to test a resume"
    assert f"after batch {stopped_at} of {total};" in message
    scores = [row["val_ade"] for row in log_rows(out) if row["kind"] == "val"]
    assert meta["best_val_ade"] == min(scores)  # the best score is saved with the state
    assert not (out / train.LOCK_FILE).exists()

    # Resumed, then SIGKILLed between saves (saved every 10 ms here, not only at validations).
    log = tmp_path / "second.log"
    process = start(train_command(scene, out, "--save-every-seconds", "0.01"), environment, log)
    wait_for_save(process, out, log, lambda m: m["batches"] > stopped_at and m["batches"] % 4)
    process.send_signal(signal.SIGKILL)
    assert process.wait(timeout=60) == -signal.SIGKILL
    killed_at = saved_meta(out)["batches"]
    assert killed_at < total, "killed too late to test a resume"
    best_before = json.loads((out / ckpt.PROVENANCE_FILE).read_text())["validation"]["val_ade"]

    # The same command again: it resumes where the last save left off and finishes.
    finished = subprocess.run(
        train_command(scene, out), cwd=REPO, env=environment, capture_output=True, text=True
    )
    assert finished.returncode == 0, finished.stderr
    assert json.loads(finished.stdout)["status"] == "finished"
    meta = saved_meta(out)
    assert meta["runs"] == 3 and meta["batches"] == total
    assert sorted(p.name for p in out.iterdir() if p.name.startswith(".")) == []  # no torn write
    best_after = json.loads((out / ckpt.PROVENANCE_FILE).read_text())["validation"]["val_ade"]
    assert best_after <= best_before  # the resumed run never replaced a better model
    assert_same_training(out, reference)


# --- the library: best score, repair, lock, config checks, signals ----------------------------


@pytest.fixture(scope="module")
def tiny(tiny_train_config) -> train.TrainConfig:
    """The tiny model's training config (conftest): 3 epochs of 4 batches on the scene."""
    return tiny_train_config


@pytest.fixture(scope="module")
def finished(tiny_training) -> Path:
    """Its uninterrupted in-process training (conftest: 12 batches)."""
    return tiny_training


def tiny_config(tiny, **changes) -> train.TrainConfig:
    return dataclasses.replace(tiny, **changes)


@pytest.mark.slow  # four trainings after the shared one
def test_stopped_runs_resume_exactly_with_best_score(tiny, finished, tmp_path):
    config = tiny_config(tiny)
    for stop in (3, 6, 7):  # mid-epoch, at a validation, mid-log of the next epoch
        result = train.train_and_evaluate(
            dataclasses.replace(config, stop_after_batches=stop), tmp_path, progress=False
        )
        assert (result["status"], result["batches_done"]) == ("stopped", stop)
    meta = saved_meta(tmp_path)
    assert meta["best_val_ade"] == min(
        r["val_ade"] for r in log_rows(tmp_path) if r["kind"] == "val"
    )
    train.train_and_evaluate(config, tmp_path, progress=False)
    assert_same_training(tmp_path, finished)


@pytest.mark.slow  # two trainings after the shared one
def test_first_format_state_resumes(tiny, finished, tmp_path):
    """State files of the first format (the committed checkpoints'): the state alone in the
    msgpack, counters in the json."""
    config = tiny_config(tiny)
    train.train_and_evaluate(
        dataclasses.replace(config, stop_after_batches=5), tmp_path, progress=False
    )
    content = saved_state(tmp_path)
    (tmp_path / ckpt.TRAIN_STATE_FILE).write_bytes(ckpt.to_bytes(content["state"]))
    meta = saved_meta(tmp_path)
    for new in ("format", "pending", "data_sha256"):
        meta.pop(new)
    meta["best_val_ade"] = meta["best_val_ade"] or float("inf")
    (tmp_path / ckpt.TRAIN_META_FILE).write_text(json.dumps(meta))
    train.train_and_evaluate(config, tmp_path, progress=False)
    state = saved_state(tmp_path)["state"]
    for a, b in zip(leaves(state), leaves(saved_state(finished)["state"]), strict=True):
        np.testing.assert_array_equal(a, b)


def copy_model(source: Path, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)
    for name in (ckpt.CONFIG_FILE, ckpt.GENERATOR_FILE, ckpt.PROVENANCE_FILE):
        (target / name).write_bytes((source / name).read_bytes())


@pytest.mark.slow  # a training after the shared one
def test_a_better_model_without_state_is_never_replaced(tiny, finished, tmp_path):
    """The issue's loss: a model saved before any training state (killed early, old code); the
    rerun starts from batch 0 but keeps that model unless it validates better."""
    copy_model(finished, tmp_path)
    provenance = json.loads((tmp_path / ckpt.PROVENANCE_FILE).read_text())
    provenance["validation"]["val_ade"] = 1e-6  # better than anything this training reaches
    ckpt.write_json(tmp_path / ckpt.PROVENANCE_FILE, provenance)
    before = (tmp_path / ckpt.GENERATOR_FILE).read_bytes()
    result = train.train_and_evaluate(tiny_config(tiny), tmp_path, progress=False)
    assert result["validation"]["val_ade"] == 1e-6
    assert (tmp_path / ckpt.GENERATOR_FILE).read_bytes() == before
    assert saved_meta(tmp_path)["best_val_ade"] == 1e-6


def test_a_model_without_a_score_is_not_trained_over(tiny, tmp_path):
    model = tiny.model
    ckpt.save_model(tmp_path, model, init_generator(jax.random.PRNGKey(0), model), {"scene": "x"})
    with pytest.raises(ckpt.CheckpointError, match="no validation score"):
        train.train_and_evaluate(tiny_config(tiny), tmp_path, progress=False)


@pytest.mark.slow  # a training after the shared one
@pytest.mark.parametrize("damage", ["older model", "garbage"])
def test_model_files_are_repaired_from_the_state(tiny, finished, tmp_path, damage):
    """A kill between writing the state and the model files leaves an older or torn model
    beside a state that knows the best one: the rerun writes the state's best back."""
    for path in finished.iterdir():
        (tmp_path / path.name).write_bytes(path.read_bytes())
    generator = tmp_path / ckpt.GENERATOR_FILE
    if damage == "garbage":
        generator.write_bytes(b"\x00torn")
    else:
        model = tiny.model
        generator.write_bytes(ckpt.to_bytes(init_generator(jax.random.PRNGKey(1), model)))
    torn = tmp_path / f".{ckpt.GENERATOR_FILE}.12345.abcdef"  # a write the kill cut short
    torn.write_bytes(b"\x00")
    result = train.train_and_evaluate(tiny_config(tiny), tmp_path, progress=False)
    assert result["status"] == "finished"
    assert generator.read_bytes() == (finished / ckpt.GENERATOR_FILE).read_bytes()
    assert not torn.exists()


def test_one_training_per_folder(tiny, tmp_path):
    with train.workdir_lock(tmp_path):
        with pytest.raises(ckpt.CheckpointError, match="another training is writing there"):
            train.train_and_evaluate(tiny_config(tiny), tmp_path, progress=False)
    assert not (tmp_path / train.LOCK_FILE).exists()
    with train.workdir_lock(tmp_path):  # free again
        pass


@pytest.mark.parametrize(
    "changes, field",
    [
        ({"num_epochs": 0}, "num_epochs"),
        ({"max_minutes": -1.0}, "max_minutes"),
        ({"max_minutes": 0.0}, "max_minutes"),
        ({"max_minutes": float("nan")}, "max_minutes"),
        ({"batch_size": 0}, "batch_size"),
        ({"seed": -1}, "seed"),
        ({"seed": 2**32}, "seed"),
        ({"g_learning_rate": float("inf")}, "g_learning_rate"),
        ({"save_every_minutes": 2.0}, "save_every_minutes"),
        ({"d_steps": 0, "g_steps": 0}, "d_steps"),
        ({"scene": "mars"}, "scene"),
    ],
)
def test_bad_config_is_refused_before_any_work(tiny, tmp_path, changes, field):
    config = tiny_config(tiny, data_dir=str(tmp_path / "no-data"), **changes)
    with pytest.raises(ValueError, match=rf"^TrainConfig\.{field}"):
        train.train_and_evaluate(config, tmp_path / "out", progress=False)
    assert not (tmp_path / "out").exists()


def test_interrupt_handlers_are_installed_for_the_duration(capsys):
    before = {number: signal.getsignal(number) for number in (signal.SIGINT, signal.SIGTERM)}
    with train.interrupt_requests() as request:
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)  # the handler runs between bytecodes of the main thread
        assert request.signal == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):  # a second signal stops at once
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.01)
    assert "SIGTERM: finishing the current step" in capsys.readouterr().err
    assert {n: signal.getsignal(n) for n in before} == before
