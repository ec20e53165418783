"""The study under jax.distributed: two processes on this machine give the one-process tables."""

import os
import socket
import subprocess
import sys

import pytest

from pathlib import Path

ARGV = [
    sys.executable, "-m", "crowdjax.cli", "run", "--smoke", "--trials", "5",
    "--conditions", "cooperative,aggressive", "--chunk-trials", "2",
]  # fmt: skip
# A host predictor (a PyTorch model called back from the compiled loop) runs on each process.
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TORCH_LINEAR = EXAMPLES / "torch_predictor" / "torch_linear.py"
PREDICTORS = {
    "cv": ["--predictors", "cv"],
    "host": ["--plugin", str(TORCH_LINEAR), "--predictors", "torch-linear"],
}


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("localhost", 0))
        return probe.getsockname()[1]


@pytest.mark.slow
@pytest.mark.parametrize("predictors", list(PREDICTORS))
def test_two_processes_give_the_one_process_trials(tmp_path, predictors):
    """Each process has one CPU device: a global mesh of two, chunks split between the
    processes, gathered to every process; process 0 alone writes the results. A host predictor
    is called by each process for its own chunks, with the same results."""
    argv = ARGV + PREDICTORS[predictors]
    alone = subprocess.run(
        argv + ["--out", str(tmp_path / "alone")], capture_output=True, text=True, timeout=600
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
            subprocess.Popen(argv + ["--out", str(out)], env=env, stderr=subprocess.PIPE, text=True)
        )
    errors = [process.communicate(timeout=600)[1] for process in processes]
    assert [process.returncode for process in processes] == [0, 0], [e[-2000:] for e in errors]
    assert "on 2 cpu devices in 2 processes" in errors[0]
    expected = (tmp_path / "alone" / "trials.csv").read_bytes()
    assert (tmp_path / "together" / "trials.csv").read_bytes() == expected
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alone", "together"]  # nothing else
