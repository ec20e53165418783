"""Trials per second of one closed-loop scene with 8 wall segments against the same scene
without them (issue: walls at no less than 70 % of the open floor's rate).

The scene: a 2.5 m wide, 20 m long corridor, each wall 4 segments of 5 m (8 in all), the robot
along its middle towards a goal 30 m away (every trial runs all ``--steps`` control steps, so
both batches do the same number of steps), 4 ORCA humans (two towards the robot, two its way);
the ``crowdjax`` profile's sampling MPC with ``cv``. The same trial keys and scenes both ways;
the walled batch's humans run RVO2's obstacle lines and the MPC scores its rollouts against the
walls. Each program is compiled first, then the two are timed alternately ``--repeats`` times
(the machine is shared: the best of each is the rate). Writes ``walls_rate.json`` beside it.

    python benchmarks/walls_rate.py [--trials 256] [--steps 200] [--repeats 3]
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import json
import os
import platform
import re
import subprocess
import tempfile
import time
from pathlib import Path

import breakdown
import jax
import jax.numpy as jnp

from crowdjax.predict import get_predictor
from crowdjax.profiles import get_profile
from crowdjax.request import study_params
from crowdjax.rollout import run_trials
from crowdjax.sim.obstacles import obstacles_from_polygons
from crowdjax.sim.scenarios import agents_scene, trial_keys

LENGTH, WIDTH, PIECES = 20.0, 2.5, 4
# (part, scope), first match wins: the humans' ORCA by stage, then breakdown.py's parts.
ORCA_SCOPES = (
    ("orca: neighbours", "obstacle_neighbors"),
    ("orca: obstacle lines", "neighbor_orca_lines"),
    ("orca: 3-D fallback", "linear_program_3"),
    ("orca: 2-D program", "linear_program_2"),
)


def corridor_segments() -> list:
    """8 wall segments: each side of the corridor cut in 4."""
    step = LENGTH / PIECES
    segments = []
    for y in (0.0, WIDTH):
        segments += [[(i * step, y), ((i + 1) * step, y)] for i in range(PIECES)]
    return segments


def scenes(keys, config, walls: bool):
    half = 0.5 * WIDTH
    obstacles = obstacles_from_polygons(corridor_segments()) if walls else None

    def one(key):
        jitter = jax.random.uniform(key, (4, 2), minval=-0.2, maxval=0.2)
        start = jnp.array([[8.0, 0.8], [10.0, 1.7], [3.5, 1.7], [5.0, 0.8]]) + jitter
        goal = jnp.stack([jnp.array([-1.0, -1.0, 21.0, 21.0]), start[:, 1]], axis=-1)
        speed = jnp.array([0.8, 0.8, 0.5, 0.5])
        scene = agents_scene(
            0, jnp.array([1.0, half]), jnp.array([30.0, half]), start, goal, speed, config
        )
        return scene.replace(obstacles=obstacles)

    return jax.vmap(one)(keys)


def part_of(op_name: str) -> str:
    """The part of an operation by its source scope: an ORCA stage, else breakdown.py's part."""
    for part, scope in ORCA_SCOPES:
        if re.search(rf"(^|[/(]){scope}[/)]", op_name):
            return part
    part = breakdown.part_of(op_name)
    return "orca: the rest" if part == "orca" else part


def traced_parts(run, batch) -> dict:
    """``{part: [milliseconds, operations]}`` of one traced call of ``run(batch)``."""
    parts_by_op = breakdown.op_parts(run.lower(batch).compile().as_text(), part_of)
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir, create_perfetto_trace=True)
        jax.block_until_ready(run(batch))
        jax.profiler.stop_trace()
        micros, counts = breakdown.traced_ops(trace_dir)
    out = collections.defaultdict(lambda: [0.0, 0])
    for op, value in micros.items():
        if op in parts_by_op:
            out[parts_by_op[op]][0] += value / 1e3
            out[parts_by_op[op]][1] += counts[op]
    return dict(sorted(out.items()))


def programs(trials: int, steps: int):
    """``(run, {"open": scenes, "walls": scenes})``: the jitted closed loop of ``trials`` trials
    of ``steps`` control steps and the two batches of scenes it is timed on."""
    profile = get_profile("crowdjax")
    predictor = get_predictor("cv")
    config = profile.trial_config("cv", False)
    world = dataclasses.replace(config.world, max_humans=4, num_steps=steps)
    config = dataclasses.replace(config, world=world)
    study = study_params(profile, None)
    weights = profile.wiring("cv").weights
    keys = trial_keys(jax.random.key(0), trials)
    batched = jax.tree.map(lambda x: jnp.broadcast_to(x, (trials, *jnp.shape(x))), weights)

    @jax.jit
    def run(scenes):
        record = run_trials(
            keys,
            scenes,
            study.sim,
            batched,
            study.cost,
            predictor.init(keys[0]),
            predictor=predictor,
            config=config,
        )
        return record.control.world.active.sum(), record.collided.sum()

    batches = {"open": scenes(keys, world, False), "walls": scenes(keys, world, True)}
    return run, batches


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--trials", type=int, default=256)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=str(Path(__file__).with_suffix(".json")))
    parser.add_argument("--breakdown", action="store_true", help="trace each, by part")
    args = parser.parse_args(argv)

    run, batches = programs(args.trials, args.steps)
    compile_seconds, best, steps = {}, {}, {}
    for name, batch in batches.items():
        begin = time.perf_counter()
        steps[name] = int(jax.block_until_ready(run(batch))[0])
        compile_seconds[name] = time.perf_counter() - begin
    for _ in range(args.repeats):
        for name, batch in batches.items():
            begin = time.perf_counter()
            jax.block_until_ready(run(batch))
            seconds = time.perf_counter() - begin
            best[name] = min(best.get(name, float("inf")), seconds)
    rate = {name: args.trials / seconds for name, seconds in best.items()}
    parts = (
        {name: traced_parts(run, batch) for name, batch in batches.items()}
        if args.breakdown
        else None
    )
    commit = subprocess.run(
        ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    result = dict(
        trials=args.trials,
        steps=args.steps,
        repeats=args.repeats,
        active_steps=steps,
        first_call_seconds=compile_seconds,
        best_seconds=best,
        trials_per_second=rate,
        ratio=rate["walls"] / rate["open"],
        breakdown_ms_and_operations=parts,
        machine=platform.processor() or platform.machine(),
        cpus=os.cpu_count(),
        load=os.getloadavg(),
        commit=commit,
        date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        jax=jax.__version__,
        devices=[str(d) for d in jax.devices()],
    )
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
