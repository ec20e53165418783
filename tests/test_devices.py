"""The study split across devices: the same trials.csv on one CPU device and on four."""

import os
import subprocess
import sys

import pytest

from crowdjax.cli import use_cpu_devices


def _run(tmp_path, devices: int):
    out = tmp_path / f"devices_{devices}"
    env = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    argv = [
        sys.executable, "-m", "crowdjax.cli", "run", "--smoke", "--trials", "5",
        "--predictors", "cv,cvn", "--conditions", "cooperative,aggressive",
        "--chunk-trials", "2", "--out", str(out),
    ]  # fmt: skip
    done = subprocess.run(argv, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    chunks = 3  # 5 trials in chunks of 2: the progress names the devices they run on
    assert f"on {min(chunks, devices)} cpu device" in done.stderr
    return (out / "trials.csv").read_bytes()


@pytest.mark.slow
def test_one_and_four_devices_give_the_same_trials(tmp_path):
    """5 trials in chunks of 2: three chunks, run one after another on one device and side by
    side on three of four (a group of fewer chunks than devices leaves the others idle)."""
    one, four = _run(tmp_path, 1), _run(tmp_path, 4)
    assert one.count(b"\n") == 1 + 2 * 2 * 5  # header, 2 predictors x 2 conditions x 5 trials
    assert one == four


def test_crowdjax_commands_use_one_cpu_device_per_core(monkeypatch):
    """`crowdjax run` sets one JAX CPU device per core, and leaves a count already set."""
    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 2}, raising=False)
    use_cpu_devices()
    assert os.environ["XLA_FLAGS"] == "--xla_force_host_platform_device_count=3"
    monkeypatch.setenv(
        "XLA_FLAGS", "--xla_cpu_max_isa=AVX --xla_force_host_platform_device_count=1"
    )
    use_cpu_devices()
    assert os.environ["XLA_FLAGS"].endswith("device_count=1")
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_max_isa=AVX")
    use_cpu_devices()
    assert os.environ["XLA_FLAGS"] == (
        "--xla_cpu_max_isa=AVX --xla_force_host_platform_device_count=3"
    )
