"""Trials per second of the replay conditions, per scene and predictor, after compilation.

    python benchmarks/replay_rate.py [--trials 256] [--scenes eth,hotel,univ,zara1,zara2]
        [--predictors cv,cvn,sgan-1,sgan-20] [--data DIR] [--out benchmarks/replay_rate.json]

For each scene alone (padded to its own crowd size: univ's 68 slots make it the most
expensive), each predictor of the ``crowdjax`` profile with its committed weights and, for
S-GAN, the scene's leave-one-out model: one ``evaluate`` call of ``--trials`` trials to
compile, then the same call timed (with ``--orca-ratio`` cv also with ORCA computed, which a
batch without goal seekers skips). Reports trials/s, the success rate (long trials cost more
ticks) and the machine's load before and after each timed call (a shared machine halves these
rates).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

import jax

from crowdjax.evaluate import evaluate, stack_weights
from crowdjax.profiles import get_profile
from crowdjax.request import (
    Batch,
    build_predictor,
    leave_one_out_checkpoints,
    predictor_params,
    replay_setup,
)

SCENES = ("eth", "hotel", "univ", "zara1", "zara2")
PREDICTORS = ("cv", "cvn", "sgan-1", "sgan-20")


def measure(scene: str, name: str, trials: int, data_dir, orca: bool = False) -> dict:
    profile = get_profile("crowdjax")
    conditions = [f"replay-{scene}"]
    data, _ = replay_setup(profile, conditions, [name], None, False, data_dir)
    own = dict(leave_one_out_checkpoints(profile, conditions, [name], None))
    predictor = build_predictor(name, profile, own.get(conditions[0]))
    batch = Batch(profile, tuple(conditions), trials, False, Path("."), replay=data)
    config, study = batch.trial_config(name), batch.study_params()
    if orca:  # as before ORCA was skipped for batches without goal seekers
        world = dataclasses.replace(config.world, reactive_humans=True)
        config = dataclasses.replace(config, world=world)
    params = predictor_params(predictor, profile, own.get(conditions[0]), 0)
    weights = stack_weights([profile.wiring(name).weights])

    def call():
        metrics = evaluate(predictor, params, trials, conditions, weights, config, study)
        return jax.block_until_ready(metrics)

    start = time.perf_counter()
    call()
    first = time.perf_counter() - start
    before = os.getloadavg()[0]
    start = time.perf_counter()
    metrics = call()
    seconds = time.perf_counter() - start
    success = float(jax.device_get(metrics.success).mean())
    return dict(
        scene=scene,
        predictor=name,
        orca=config.world.reactive_humans,
        slots=config.world.max_humans,
        trials=trials,
        compile_seconds=round(first - seconds, 1),
        seconds=round(seconds, 2),
        trials_per_second=round(trials / seconds, 2),
        success_rate=round(success, 3),
        load_before=round(before, 2),
        load_after=round(os.getloadavg()[0], 2),
    )


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--trials", type=int, default=256)
    parser.add_argument("--scenes", default=",".join(SCENES))
    parser.add_argument("--predictors", default=",".join(PREDICTORS))
    parser.add_argument("--data", default=None, help="ETH/UCY root (default: $CROWDJAX_DATA)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/replay_rate.json"))
    parser.add_argument(
        "--orca-ratio",
        action="store_true",
        help="also time cv with ORCA computed (as before it was skipped) on every scene",
    )
    args = parser.parse_args(argv)
    rows = []
    for scene in args.scenes.split(","):
        names = args.predictors.split(",")
        variants = [(name, False) for name in names] + ([("cv", True)] if args.orca_ratio else [])
        for name, orca in variants:
            rows.append(measure(scene, name, args.trials, args.data, orca))
            print(json.dumps(rows[-1]), flush=True)
    args.out.write_text(json.dumps(dict(cpus=os.cpu_count(), rows=rows), indent=2) + "\n")


if __name__ == "__main__":
    main()
