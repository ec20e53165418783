"""Environment steps per second of ``crowdjax.env`` at 4096 environments, after compilation.

    python benchmarks/env_rate.py [--envs 4096] [--steps 200] [--repeats 3]
        [--conditions cooperative,circle-crossing-5] [--policies goal,random]
        [--out benchmarks/env_rate.json] [--smoke]

Per condition and policy: one jitted ``lax.scan`` of ``--steps`` steps of ``jax.vmap(env.step)``
over ``--envs`` environments (gymnax's ``step``: the world step, the reward and the automatic
reset of finished episodes), the actions from ``goal_action`` (head to the goal) or uniform in the
action ``Box``; the first call compiles (its time minus a timed call is the compile time), then
the best of ``--repeats`` timed calls gives env steps/s = envs x steps / seconds. One JAX device
(as an RL library runs an environment batch). The machine (CPU model, cores), JAX's version, the
commit and the load (``os.getloadavg``) before and after each timed call go into the JSON: a
shared machine lowers these rates.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import subprocess
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from crowdjax import env as crowd_env

HERE = Path(__file__).resolve().parent


def cpu_model() -> str:
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return platform.processor() or "unknown"
    for line in text.splitlines():
        if line.startswith("Model name:"):
            return line.split(":", 1)[1].strip()
    return "unknown"


def commit() -> str:
    try:
        result = subprocess.run(
            ["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=HERE
        )
        return result.stdout.strip() or "unknown"
    except OSError:
        return "unknown"


def load() -> list[float]:
    return [round(x, 2) for x in os.getloadavg()]


def batch_run(env, num_envs: int, num_steps: int, policy: str):
    """Jitted ``run(key, params) -> (episodes ended, reward sum)`` of ``num_steps`` batched steps."""
    step = jax.vmap(env.step, in_axes=(0, 0, 0, None))
    reset = jax.vmap(env.reset, in_axes=(0, None))
    goal = jax.vmap(crowd_env.goal_action, in_axes=(0, None))

    def run(key, params):
        reset_key, steps_key = jax.random.split(key)
        _, state = reset(jax.random.split(reset_key, num_envs), params)
        speed = params.sim.robot_max_speed

        def body(carry, step_key):
            state, ended, total = carry
            action_key, env_key = jax.random.split(step_key)
            if policy == "goal":
                action = goal(state, params)
            else:
                action = jax.random.uniform(action_key, (num_envs, 2), minval=-speed, maxval=speed)
            _, state, reward, terminated, truncated, _ = step(
                jax.random.split(env_key, num_envs), state, action, params
            )
            ended = ended + jnp.sum(terminated | truncated)
            return (state, ended, total + jnp.sum(reward)), None

        start = (state, jnp.asarray(0, jnp.int32), jnp.asarray(0.0, jnp.float32))
        (_, ended, total), _ = jax.lax.scan(body, start, jax.random.split(steps_key, num_steps))
        return ended, total

    return jax.jit(run)


def measure(condition: str, policy: str, num_envs: int, num_steps: int, repeats: int) -> dict:
    env, params = crowd_env.make(condition)
    run = batch_run(env, num_envs, num_steps, policy)
    key = jax.random.key(0)
    start = time.perf_counter()
    jax.block_until_ready(run(key, params))
    first = time.perf_counter() - start
    times, loads = [], []
    for repeat in range(repeats):
        before = load()
        start = time.perf_counter()
        ended, total = jax.block_until_ready(run(jax.random.key(repeat + 1), params))
        times.append(time.perf_counter() - start)
        loads.append({"before": before, "after": load()})
    best = min(times)
    return {
        "condition": condition,
        "policy": policy,
        "humans": params.world.max_humans,
        "envs": num_envs,
        "steps": num_steps,
        "compile_seconds": round(first - best, 2),
        "seconds": [round(t, 3) for t in times],
        "env_steps_per_second": round(num_envs * num_steps / best),
        "episodes_ended": int(ended),
        "mean_reward_per_step": float(total) / (num_envs * num_steps),
        "load": loads,
    }


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--envs", type=int, default=4096)
    parser.add_argument("--steps", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--conditions", default="cooperative,circle-crossing-5")
    parser.add_argument("--policies", default="goal,random")
    parser.add_argument("--out", type=Path, default=HERE / "env_rate.json")
    parser.add_argument("--smoke", action="store_true", help="64 environments, 10 steps")
    args = parser.parse_args(argv)
    if args.smoke:
        args.envs, args.steps, args.repeats = 64, 10, 1
    report = {
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "commit": commit(),
        "command": "python benchmarks/env_rate.py"
        + (" --smoke" if args.smoke else "")
        + f" --envs {args.envs} --steps {args.steps} --repeats {args.repeats}"
        + f" --conditions {args.conditions} --policies {args.policies}",
        "machine": {
            "cpu": cpu_model(),
            "cores": os.cpu_count(),
            "jax": jax.__version__,
            "devices": [str(d) for d in jax.devices()],
        },
        "load_start": load(),
        "results": [],
    }
    for condition in args.conditions.split(","):
        for policy in args.policies.split(","):
            result = measure(condition, policy, args.envs, args.steps, args.repeats)
            report["results"].append(result)
            print(
                f"{condition} {policy}: {result['env_steps_per_second']:,} env steps/s "
                f"({args.envs} envs x {args.steps} steps, compile {result['compile_seconds']} s, "
                f"load {result['load'][-1]['after']})",
                flush=True,
            )
    report["load_end"] = load()
    temporary = args.out.with_suffix(".tmp")
    temporary.write_text(json.dumps(report, indent=2) + "\n")
    temporary.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
