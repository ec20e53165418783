"""The whole study at scale: 10 000 trials per condition and predictor (120 000 closed-loop
trials), timed.

    python experiments/scale.py [--trials 10000] [--out experiments/scale] [--work out/scale]

Runs ``crowdjax.study.run_study`` (all three conditions; cv, cvn, sgan-1, sgan-20 of the
``crowdjax`` profile with their committed weights; seed 0) into ``--work`` (not committed: its
``trials.csv`` has a row per trial), then copies the small outputs (``report.md``,
``summary.csv``, ``tests.csv``, ``table_navigation.md``, ``table_prediction.md``) into ``--out``
with ``record.json``: the wall time (compilation, every chunk, tables and figures included), the
trials per second, the devices (one JAX CPU device per core, as ``crowdjax run`` uses), the
machine's load before and after, and the command.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import jax

from crowdjax.cli import use_cpu_devices
from crowdjax.request import Request
from crowdjax.study import run_study

KEPT = ("report.md", "summary.csv", "tests.csv", "table_navigation.md", "table_prediction.md")


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=10_000)
    parser.add_argument("--out", type=Path, default=Path("experiments/scale"))
    parser.add_argument("--work", type=Path, default=Path("out/scale"))
    args = parser.parse_args(argv)
    use_cpu_devices()  # as `crowdjax run` does: one JAX device per core on a CPU
    before = load()
    start = time.perf_counter()
    run_study(Request(args.work, num_trials=args.trials, overwrite=True))
    seconds = time.perf_counter() - start
    args.out.mkdir(parents=True, exist_ok=True)
    for name in KEPT:
        shutil.copy(args.work / name, args.out / name)
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=False
    ).stdout.strip()
    total = 3 * 4 * args.trials
    record = dict(
        command=" ".join(["python", "experiments/scale.py", *(argv or sys.argv[1:])]),
        commit=commit,
        trials=total,
        wall_seconds=round(seconds, 1),
        trials_per_second=round(total / seconds, 1),
        devices=[str(d) for d in jax.devices()],
        cpus=os.cpu_count(),
        load_before=before,
        load_after=load(),
    )
    (args.out / "record.json").write_text(json.dumps(record, indent=2) + "\n")
    print(json.dumps(record, indent=2))


if __name__ == "__main__":
    main()
