"""Draw one simulated trial of each condition (cooperative, aggressive, distracted).

    python experiments/conditions.py --out DIR [--trial 0] [--seed 0] [--smoke]

Writes ``DIR/conditions.png``: the straight-to-goal robot (``mpc.controller.straight_to_goal``
at 0.8 m/s, which ignores its CV predictions) among the humans of each condition, the three
conditions in one jitted call of the closed loop (``evaluate.trial_record``).
"""

from __future__ import annotations

import argparse
import functools
import os

import jax
import jax.numpy as jnp

from crowdjax import plots, tables
from crowdjax.config import SimParams, StudyParams, WorldConfig
from crowdjax.evaluate import trial_record
from crowdjax.mpc.controller import StraightToGoalWeights, straight_to_goal
from crowdjax.predict import get_predictor
from crowdjax.rollout import TrialConfig
from crowdjax.sim import scenarios


@functools.partial(jax.jit, static_argnums=(0, 1))
def _trials(predictor, config, key, weights, study):
    """Scenes and records of trial ``key`` under every condition, axes ``(C, 1)``."""

    def one(condition):
        return trial_record(predictor, config, {}, key, condition, weights, study)

    conditions = jnp.arange(len(scenarios.SIMULATED))
    return jax.tree.map(lambda x: x[:, None], jax.vmap(one)(conditions))


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", required=True, help="output directory")
    parser.add_argument("--seed", type=int, default=0, help="base PRNG seed")
    parser.add_argument("--trial", type=int, default=0, help="trial index (fold_in of the seed)")
    parser.add_argument("--smoke", action="store_true", help="short rollout (CI)")
    args = parser.parse_args(argv)

    world_config = WorldConfig(num_steps=40 if args.smoke else 160)
    config = TrialConfig(world=world_config, controller=straight_to_goal())
    predictor = get_predictor("cv")
    key = jax.random.fold_in(jax.random.key(args.seed), args.trial)
    weights = StraightToGoalWeights(speed=0.8)
    sim_params = SimParams()
    scenes, records = _trials(predictor, config, key, weights, StudyParams(sim=sim_params))
    # The picture also shows where everyone goes after the robot's trial ends (a distracted
    # walker's return): the same trial once more with a goal tolerance of 0, which the robot
    # never comes within, so the world runs on; the trial itself ends at its first ``done``.
    running = StudyParams(sim=sim_params.replace(goal_tolerance=0.0))
    _, running_records = _trials(predictor, config, key, weights, running)
    outputs = running_records.control.world._replace(done=records.control.world.done)
    trials = tables.condition_trials(scenes, records, outputs, sim_params, scenarios.SIMULATED)
    os.makedirs(args.out, exist_ok=True)
    path = os.path.join(args.out, "conditions.png")
    plots.simulated_conditions(trials, path, dt=world_config.dt)
    print(path)


if __name__ == "__main__":
    main()
