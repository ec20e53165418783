"""Closed-loop trials per second: Social GAN as a PyTorch host predictor against the Flax port.

Both run the authors' checkpoint (``../shared/models/pred2nav_sgan_eth/sgan.pt``) with 20 samples
in the crowdjax profile's closed loop (its ``sgan-20`` wiring and weights, 30 s trials, one
prediction every 4 control steps), one condition, on one JAX CPU device: the Flax predictor
inside the compiled program, the PyTorch one (``examples/torch_predictor/sgan_torch.py``, noise
from per-trial ``torch.Generator``s seeded from the trial keys) through
:mod:`crowdjax.predict.host`, once per tick for each chunk of trials. Each predictor's program is
compiled before its first chunk starts (``evaluate``'s ``progress(0)``): ``seconds`` are the
trials' after that, ``before_first_chunk_seconds`` the compilation (the first size only).

    python benchmarks/host_rate.py [--trials 512,4096] [--out benchmarks/host_rate.json]
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import os
import platform
import subprocess
import time
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]
CHECKPOINT = REPOSITORY.parent / "shared" / "models" / "pred2nav_sgan_eth" / "sgan.pt"


def _command(argv: list[str]) -> str:
    try:
        return subprocess.run(argv, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def machine() -> dict:
    cpu = {}
    for line in _command(["lscpu"]).splitlines():
        key, _, value = line.partition(":")
        if key in ("Model name", "CPU(s)", "Thread(s) per core", "Core(s) per socket"):
            cpu[key] = value.strip()
    return {
        "cpu": cpu,
        "usable_cores": len(os.sched_getaffinity(0)),
        "python": platform.python_version(),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", default="512,4096", help="comma-separated trial counts")
    parser.add_argument("--condition", default="cooperative")
    parser.add_argument("--out", default=str(Path(__file__).with_name("host_rate.json")))
    options = parser.parse_args()
    sizes = sorted(int(n) for n in options.trials.split(","))

    import jax
    import torch

    from crowdjax.evaluate import evaluate
    from crowdjax.predict import get_predictor, load_params
    from crowdjax.profiles import get_profile
    from crowdjax.request import study_params

    spec = importlib.util.spec_from_file_location(
        "sgan_torch", REPOSITORY / "examples" / "torch_predictor" / "sgan_torch.py"
    )
    sgan_torch = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(sgan_torch)

    profile = get_profile("crowdjax")
    wiring = profile.wiring("sgan-20")
    config = profile.trial_config("sgan-20")
    study = study_params(profile)
    flax = get_predictor("sgan-20", checkpoint=str(CHECKPOINT), **dict(wiring.options))
    calls = []

    def counted(function):
        def call(*arrays):
            calls.append(arrays[0].shape[0])
            return function(*arrays)

        return call

    generator, args = sgan_torch.load_generator(CHECKPOINT)
    function = sgan_torch.host_function(
        generator, int(args["obs_len"]), 20, flax.pred_len, "random"
    )
    from crowdjax.predict.host import host_predictor

    host = host_predictor("torch-sgan-20", counted(function), 20, flax.pred_len)
    predictors = {"flax sgan-20": flax, "torch sgan-20 (host)": host}
    load = _command(["uptime"])
    results = []
    for label, predictor in predictors.items():
        params = load_params(predictor, str(CHECKPOINT), jax.random.key(0))

        def run(trials, predictor=predictor, params=params):
            """Seconds before the first chunk starts (compilation) and after (the trials)."""
            begin, started = time.perf_counter(), []

            def progress(done):
                if not started:
                    started.append(time.perf_counter())

            metrics = evaluate(
                predictor,
                params,
                trials,
                [options.condition],
                wiring.weights,
                config,
                study,
                progress=progress,
            )
            jax.block_until_ready(metrics)
            return started[0] - begin, time.perf_counter() - started[0], metrics

        for trials in sizes:
            del calls[:]
            compile_seconds, seconds, metrics = run(trials)
            row = {
                "predictor": label,
                "trials": trials,
                "seconds": round(seconds, 2),
                "trials_per_second": round(trials / seconds, 2),
                "before_first_chunk_seconds": round(compile_seconds, 2),
                "success_rate": round(float(metrics.success.mean()), 4),
                "load_1min": os.getloadavg()[0],
            }
            if predictor is host:
                row["host_calls"] = len(calls)
                row["host_batch"] = sorted(set(calls))
            results.append(row)
            print(json.dumps(row), flush=True)
    record = {
        "what": "closed-loop trials per second, S-GAN (authors' sgan.pt, 20 samples) as a PyTorch "
        "host predictor vs the Flax port; crowdjax profile, 30 s trials, one condition, "
        "one JAX CPU device, chunks of 512",
        "condition": options.condition,
        "date_utc": datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds"),
        "commit": _command(["git", "-C", str(REPOSITORY), "rev-parse", "--short", "HEAD"]),
        "machine": machine(),
        "load_before": load,
        "load_after": _command(["uptime"]),
        "jax": jax.__version__,
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
        "results": results,
    }
    Path(options.out).write_text(json.dumps(record, indent=1) + "\n")
    print(f"wrote {options.out}")


if __name__ == "__main__":
    main()
