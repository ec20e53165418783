"""crowdjax as an installed package: a built wheel carries everything a default ``crowdjax run``
reads (``weights.json``, the default S-GAN model) and runs from any directory.

The wheel is built from a copy of the sources (a build writes ``build/`` and ``*.egg-info`` next
to them), installed into a fresh virtual environment that sees this interpreter's packages
(jax, flax, ...: nothing is downloaded) and run from an empty directory.
"""

from __future__ import annotations

import csv
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parents[1]
# What the S-GAN loader reads (crowdjax.predict.sgan.checkpoint.load_checkpoint); the training
# state, log and curves stay in the repository.
MODEL_FILES = {"config.json", "generator.msgpack", "provenance.json"}


def run(command: list, cwd: Path) -> str:
    environment = {key: value for key, value in os.environ.items() if key != "PYTHONPATH"}
    environment.setdefault("JAX_PLATFORMS", "cpu")
    environment["PIP_DISABLE_PIP_VERSION_CHECK"] = "1"
    done = subprocess.run(
        [str(part) for part in command],
        cwd=cwd,
        env=environment,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, (
        f"{command} exited {done.returncode}:\n{done.stdout}\n{done.stderr}"
    )
    return done.stdout


def build_wheel(tmp_path: Path) -> Path:
    source = tmp_path / "source"
    source.mkdir()
    for name in ("pyproject.toml", "README.md"):
        shutil.copy2(REPOSITORY / name, source / name)
    ignore = shutil.ignore_patterns("__pycache__", "*.egg-info", "build")
    for name in ("crowdjax", "checkpoints"):
        shutil.copytree(REPOSITORY / name, source / name, ignore=ignore)
    wheels = tmp_path / "wheels"
    pip_wheel = ["-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "--no-index"]
    run([sys.executable, *pip_wheel, "-w", wheels, "."], cwd=source)
    (wheel,) = wheels.glob("crowdjax-*.whl")
    return wheel


def fresh_environment(root: Path) -> Path:
    """A new virtual environment that sees this interpreter's packages; its python."""
    run(
        [sys.executable, "-m", "venv", "--without-pip", "--system-site-packages", root], root.parent
    )
    python = root / "bin" / "python"
    if sys.prefix != sys.base_prefix:  # this interpreter is a venv: its base is not enough
        import site

        purelib = run(
            [python, "-c", "import sysconfig; print(sysconfig.get_path('purelib'))"], root
        )
        lines = "".join(
            f"import site; site.addsitedir({path!r})\n" for path in site.getsitepackages()
        )
        (Path(purelib.strip()) / "parent_environment.pth").write_text(lines)
    return python


@pytest.mark.slow
def test_a_wheel_runs_the_default_study_from_any_directory(tmp_path):
    wheel = build_wheel(tmp_path)
    names = set(zipfile.ZipFile(wheel).namelist())
    modules = {
        path.relative_to(REPOSITORY).as_posix() for path in REPOSITORY.glob("crowdjax/**/*.py")
    }
    assert modules - names == set()  # pyproject's package list misses no subpackage
    for scene in ("eth", "hotel", "univ", "zara1", "zara2"):  # the leave-one-out models too
        folder = f"crowdjax/models/sgan_{scene}/"
        packaged = {name.split("/")[-1] for name in names if name.startswith(folder)}
        assert packaged == MODEL_FILES, scene
    assert "crowdjax/weights.json" in names

    environment = tmp_path / "environment"
    python = fresh_environment(environment)
    install = ["-m", "pip", "install", "--no-deps", "--force-reinstall", "--no-index"]
    run([python, *install, wheel], tmp_path)

    work = tmp_path / "work"  # an empty directory: no checkpoints/ to find by accident
    work.mkdir()
    where = "import crowdjax, crowdjax.request as r; print(crowdjax.__file__); print(r.default_checkpoint())"
    module, checkpoint = run([python, "-c", where], work).split()
    assert Path(module).is_relative_to(environment)  # the wheel's crowdjax, not the sources
    assert Path(checkpoint) == Path(module).parent / "models" / "sgan_eth"

    study = ["run", "--smoke", "--trials", "2", "--predictors", "sgan-1"]
    run(
        [environment / "bin" / "crowdjax", *study, "--conditions", "cooperative", "--out", "out"],
        work,
    )
    with open(work / "out" / "trials.csv", newline="") as handle:
        rows = list(csv.DictReader(handle))
    assert [(row["condition"], row["predictor"], row["trial"]) for row in rows] == [
        ("cooperative", "sgan-1", "0"),
        ("cooperative", "sgan-1", "1"),
    ]
    assert all(row["finite"] == "True" for row in rows)
    data = Path(os.environ.get("CROWDJAX_DATA", REPOSITORY.parent / "shared/datasets/eth_ucy"))
    if (data / "zara1" / "test").is_dir():  # a replay runs with the wheel's leave-one-out model
        replay = ["--conditions", "replay-zara1", "--data", data, "--out", "replay"]
        run([environment / "bin" / "crowdjax", *study, *replay], work)
        assert "`sgan_zara1`" in (work / "replay" / "report.md").read_text()
