"""How far the throughput goals are from what this machine gives the parts that no change of
the loop around them can avoid.

For 512 trials (``--trials``) of the ``crowdjax`` profile (one JAX device, which splits its
large operations over the cores), times one call of each part, jitted and ``vmap``-ed over the
trials: the prediction of ``sgan-20`` and ``sgan-1`` (encoder, pooling and decoder of the
committed checkpoint, once per tick) and the MPC's plan with 20 and with one sample (every
control step; random but well-formed inputs: the work does not depend on the values), and, of
the S-GAN prediction, its decoder alone (``of_which``). Each is reported per trial-step (a
tick's prediction serves ``steps_per_prediction`` control steps) against the budget a goal of
issue 9 leaves for a whole trial-step: ``1e6 / (rate x run steps per trial)`` microseconds,
with the run steps per trial of the cooperative condition at 4096 trials from
``benchmarks/results.json``. A part above its budget alone puts the goal out of reach on this
machine, whatever the rest costs. ``cores busy`` is the process's CPU time over the wall time.

    python benchmarks/bounds.py [--out benchmarks/bounds.json]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from crowdjax.config import CostParams
from crowdjax.predict.sgan.model import folded_decode
from crowdjax.predict.sgan.predictor import load_model
from crowdjax.profiles import get_profile
from crowdjax.request import build_predictor, default_checkpoint, predictor_params
from crowdjax.types import ControllerInput, ControllerParams

REPO = Path(__file__).resolve().parents[1]
GOALS = {"sgan-20": 150, "cvn": 300, "sgan-1": 1000}  # trials/s (issue 9)


def timed(function, *args, repeats: int = 5, calls: int = 5) -> tuple[float, float]:
    """Best seconds per call and the cores busy meanwhile."""
    jax.block_until_ready(function(*args))
    best, busy = float("inf"), 0.0
    for _ in range(repeats):
        cpu, wall = time.process_time(), time.perf_counter()
        for _ in range(calls):
            out = function(*args)
        jax.block_until_ready(out)
        seconds = (time.perf_counter() - wall) / calls
        if seconds < best:
            best, busy = seconds, (time.process_time() - cpu) / (calls * seconds)
    return best, busy


def prediction_part(predictor, params, config, trials: int, rng) -> tuple[float, float]:
    """One tick's prediction of ``trials`` trials: seconds, cores busy."""
    agents = config.world.max_humans + 1
    walk = np.cumsum(rng.normal(0, 0.2, (trials, config.history_length, agents, 2)), axis=1)
    history = jnp.asarray(walk, jnp.float32)
    observed = jnp.ones((trials, config.history_length, agents), bool)
    keys = jax.random.split(jax.random.key(1), trials)
    call = jax.jit(jax.vmap(lambda k, h, o: predictor.predict(params, k, h, o)))
    return timed(call, keys, history, observed)


def decoder_part(predictor, config, trials: int, rng) -> tuple[float, float]:
    """The prediction's decoder alone (its ``pred_len`` steps for every sample, given the
    context and the noise) for ``trials`` trials: seconds, cores busy."""
    checkpoint = load_model(default_checkpoint())
    model = checkpoint.config
    agents = config.world.max_humans + 1

    def normal(*shape, scale=1.0):
        return jnp.asarray(rng.normal(0, scale, (trials, *shape)), jnp.float32)

    context = normal(agents, model.decoder_h_dim - model.noise_dim)
    noise = normal(predictor.num_samples, agents, model.noise_dim)
    last = normal(agents, 2, scale=0.3)
    decoder = checkpoint.params["decoder"]
    call = jax.jit(jax.vmap(lambda c, z, d: folded_decode(decoder, c, z, d, predictor.pred_len)))
    return timed(call, context, noise, last)


def plan_part(predictor, config, weights, trials: int, rng) -> tuple[float, float]:
    """One control step's plan of ``trials`` trials: seconds, cores busy."""
    controller, humans = config.controller, config.world.max_humans
    steps = len(controller.rollout_times)

    def normal(*shape):
        return jnp.asarray(rng.normal(0, 2.0, (trials, *shape)), jnp.float32)

    inputs = ControllerInput(
        robot_position=normal(2),
        robot_velocity=normal(2),
        goal=normal(2),
        human_position=normal(humans, 2),
        human_velocity=normal(humans, 2),
        human_valid=jnp.ones((trials, humans), bool),
        human_samples=normal(predictor.num_samples, steps, humans, 2),
        ego_samples=normal(predictor.num_samples, steps, 2),
        robot_radius=jnp.full((trials,), 0.3),
        human_radius=jnp.full((trials,), 0.3),
    )
    params = ControllerParams(weights, CostParams())
    call = jax.jit(jax.vmap(lambda x: controller.plan(params, x, None, ())[0].velocity))
    return timed(call, inputs)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "bounds.json")
    parser.add_argument("--trials", type=int, default=512)
    args = parser.parse_args(argv)
    trials = args.trials
    profile, rng = get_profile("crowdjax"), np.random.default_rng(0)
    results = json.loads((REPO / "benchmarks" / "results.json").read_text())["batch"]
    arms = []
    for name in ("sgan-20", "cvn", "sgan-1"):
        predictor = build_predictor(name, profile, default_checkpoint())
        config = profile.trial_config(name)
        parts, detail = {}, {}
        if predictor.needs_checkpoint:
            params = predictor_params(predictor, profile, default_checkpoint(), 0)
            seconds, busy = prediction_part(predictor, params, config, trials, rng)
            parts["prediction"] = (seconds / config.steps_per_prediction, busy)
            seconds, busy = decoder_part(predictor, config, trials, rng)
            detail = {"decoder": (seconds / config.steps_per_prediction, busy)}
        parts["plan"] = plan_part(predictor, config, profile.wiring(name).weights, trials, rng)
        steps = results[name]["sizes"]["4096"]["run_steps_per_trial"]
        budget = 1e6 / (GOALS[name] * steps)
        used = {part: seconds * 1e6 / trials for part, (seconds, _) in parts.items()}
        arms.append(
            dict(
                arm=name,
                us_per_trial_step={part: round(us, 2) for part, us in used.items()},
                of_which={part: round(s * 1e6 / trials, 2) for part, (s, _) in detail.items()},
                cores_busy={part: round(busy, 2) for part, (_, busy) in parts.items()},
                goal_trials_per_s=GOALS[name],
                run_steps_per_trial=steps,
                budget_us_per_trial_step=round(budget, 2),
                parts_of_budget=round(sum(used.values()) / budget, 2),
            )
        )
        print(json.dumps(arms[-1]))
    record = dict(
        command="python benchmarks/bounds.py",
        trials=trials,
        devices=[str(d) for d in jax.devices()],
        load=[round(x, 2) for x in os.getloadavg()],
        arms=arms,
    )
    args.out.write_text(json.dumps(record, indent=1) + "\n")


if __name__ == "__main__":
    main()
