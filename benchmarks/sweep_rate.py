"""A sweep's trials per second per predictor, before and after it decodes only what it ranks.

    python benchmarks/sweep_rate.py [--trials 64] [--settings 4] [--repeats 3]
        [--predictors cv,cvn,sgan-1,sgan-20] [--condition cooperative]
        [--out benchmarks/sweep_rate.json]

For each predictor of the ``crowdjax`` profile, the batched call of a weight sweep
(:func:`crowdjax.evaluate.evaluate`, ``--settings`` danger values x ``--trials`` trials of one
condition, full-length trials) with the predictor as the profile builds it ("before": S-GAN
and CV decode their 12 steps, as every sweep did) and as a sweep now builds it ("after":
:func:`crowdjax.sweep.plan_predictor`, the steps the closed loop reads). Both programs are
compiled first, then timed alternately ``--repeats`` times each, so that a shared machine's
load falls on both alike; the ratio is of the median times. The ranking metrics of the two are
compared (they must agree). Writes ``--out`` with every timing and the load before each one.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import time
from pathlib import Path

import numpy as np

from crowdjax.cli import use_cpu_devices

PREDICTORS = ("cv", "cvn", "sgan-1", "sgan-20")
RANKING = ("success", "collision", "safety", "time_to_goal", "ade_mpc")


def measure(name: str, trials: int, settings: int, repeats: int, condition: str) -> dict:
    import jax

    from crowdjax.evaluate import evaluate, stack_weights
    from crowdjax.profiles import get_profile
    from crowdjax.request import Batch, build_predictor
    from crowdjax.sweep import plan_predictor, predictor_grid

    profile = get_profile("crowdjax")
    batch = Batch(profile, (condition,), trials, False, Path("."))
    dangers = tuple(16.0 * 4**i for i in range(settings))
    grid = predictor_grid(profile, name, {"danger": dangers})
    weights = stack_weights([s.weights for s in grid.settings(profile.wiring(name).weights)])
    full = build_predictor(name, profile, None)
    plan = plan_predictor(batch, name, full, grid, None, False, 0)
    params = batch.params(full, 0)
    arms = {
        "before": (full, batch.trial_config(name), batch.study_params()),
        "after": (plan.predictor, plan.batch.trial_config(name), plan.batch.study_params()),
    }

    def call(arm):
        predictor, config, study = arms[arm]
        metrics = evaluate(predictor, params, trials, (condition,), weights, config, study)
        return jax.device_get(jax.block_until_ready(metrics))

    found = {arm: dict(pred_len=arms[arm][0].pred_len, seconds=[], load=[]) for arm in arms}
    results = {}
    for arm in arms:
        start = time.perf_counter()
        results[arm] = call(arm)
        found[arm]["first_call_s"] = time.perf_counter() - start
    for _ in range(repeats):
        for arm in arms:
            found[arm]["load"].append(os.getloadavg()[0])
            start = time.perf_counter()
            call(arm)
            found[arm]["seconds"].append(time.perf_counter() - start)
    count = trials * settings
    for arm in arms:
        found[arm]["trials_per_s"] = count / statistics.median(found[arm]["seconds"])
    agree = {
        metric: bool(
            np.allclose(
                getattr(results["before"], metric),
                getattr(results["after"], metric),
                rtol=1e-6,
                equal_nan=True,
            )
        )
        for metric in RANKING
    }
    ratio = found["after"]["trials_per_s"] / found["before"]["trials_per_s"]
    return dict(predictor=name, trials=count, ranking_metrics_agree=agree, ratio=ratio, **found)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=64)
    parser.add_argument("--settings", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--predictors", default=",".join(PREDICTORS))
    parser.add_argument("--condition", default="cooperative")
    parser.add_argument("--out", default=str(Path(__file__).with_name("sweep_rate.json")))
    args = parser.parse_args()
    use_cpu_devices()  # one JAX CPU device per core, as crowdjax sweep runs
    import jax

    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    document = dict(
        machine=platform.processor() or platform.machine(),
        devices=len(jax.devices()),
        jax=jax.__version__,
        commit=commit,
        started=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        load_at_start=os.getloadavg(),
        arguments=vars(args),
        predictors=[],
    )
    for name in args.predictors.split(","):
        row = measure(name, args.trials, args.settings, args.repeats, args.condition)
        document["predictors"].append(row)
        print(
            f"{name}: before {row['before']['trials_per_s']:.1f} trials/s "
            f"(pred_len {row['before']['pred_len']}), after {row['after']['trials_per_s']:.1f} "
            f"(pred_len {row['after']['pred_len']}): {row['ratio']:.2f}x; ranking metrics agree: "
            f"{all(row['ranking_metrics_agree'].values())}",
            flush=True,
        )
        Path(args.out).write_text(json.dumps(document, indent=2) + "\n")  # kept on failure


if __name__ == "__main__":
    main()
