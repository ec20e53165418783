"""The study under jax.distributed: two processes on this machine give the one-process tables."""

import os
import socket
import subprocess
import sys

import pytest

ARGV = [
    sys.executable, "-m", "crowdjax.cli", "run", "--smoke", "--trials", "5",
    "--predictors", "cv", "--conditions", "cooperative,aggressive", "--chunk-trials", "2",
]  # fmt: skip


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("localhost", 0))
        return probe.getsockname()[1]


@pytest.mark.slow
def test_two_processes_give_the_one_process_trials(tmp_path):
    """Each process has one CPU device: a global mesh of two, chunks split between the
    processes, gathered to every process; process 0 alone writes the results."""
    alone = subprocess.run(
        ARGV + ["--out", str(tmp_path / "alone")], capture_output=True, text=True, timeout=600
    )
    assert alone.returncode == 0, alone.stderr[-2000:]
    address = f"localhost:{_free_port()}"
    processes = []
    for index in range(2):
        env = dict(
            os.environ,
            CROWDJAX_COORDINATOR=address,
            CROWDJAX_NUM_PROCESSES="2",
            CROWDJAX_PROCESS_ID=str(index),
            XLA_FLAGS="--xla_force_host_platform_device_count=1",
        )
        out = tmp_path / "together"
        processes.append(
            subprocess.Popen(ARGV + ["--out", str(out)], env=env, stderr=subprocess.PIPE, text=True)
        )
    errors = [process.communicate(timeout=600)[1] for process in processes]
    assert [process.returncode for process in processes] == [0, 0], [e[-2000:] for e in errors]
    assert "on 2 cpu devices in 2 processes" in errors[0]
    expected = (tmp_path / "alone" / "trials.csv").read_bytes()
    assert (tmp_path / "together" / "trials.csv").read_bytes() == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alone", "together"]  # nothing else
