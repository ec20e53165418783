"""PPO (rejax) on ``crowdjax.env``, then the learned policy in the closed-loop study.

``train_and_evaluate(config, workdir)``:

1. builds the environment of ``config.condition`` under the ``crowdjax`` profile with a shaped
   reward, :func:`shaped_reward`: CrowdNav's (``crowdjax.env.crowdnav_reward``) plus
   ``progress`` per metre of distance to the goal gained in the step (the potential
   ``-|p - goal|``; CrowdNav's sparse +1 alone is rarely found by a random policy in a few
   minutes);
2. trains rejax's PPO on it, in rounds of ``round_timesteps`` until ``timesteps`` or
   ``minutes`` (wall clock) is reached, one compiled program for every round;
3. saves the policy (``policy.msgpack``, ``config.json``: ``policy.save_policy``);
4. runs it as the registered controller ``ppo-policy`` in the study's closed loop
   (``crowdjax.evaluate.evaluate``) beside the profile's sampling MPC and the straight-to-goal
   robot, on the same trials (one seed: paired scenes), every one with the cv predictor, and
   writes ``results.json``.

rejax 0.1 reads gymnax's former ``step`` of five values ``(obs, state, reward, done, info)``;
gymnax 1.x returns six (``terminated`` and ``truncated`` apart): :class:`RejaxEnv` adapts one
to the other (``done = terminated | truncated``, as gymnax 0.0 had it).
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from policy import PolicyConfig, PolicyWeights, save_policy
from rejax import PPO

from crowdjax import env as crowd_env
from crowdjax.evaluate import evaluate, stack_weights
from crowdjax.mpc.controller import get_controller
from crowdjax.predict import get_predictor
from crowdjax.profiles import get_profile


@dataclasses.dataclass(frozen=True)
class Config:
    condition: str = "cooperative"  # the training condition
    timesteps: int = 3_000_000  # at most this many environment steps
    minutes: float = 4.0  # at most this long (wall clock, training only)
    round_timesteps: int = 131_072  # per compiled round (one evaluation each)
    num_envs: int = 64
    num_steps: int = 128  # per environment per PPO iteration
    num_epochs: int = 4
    num_minibatches: int = 8
    learning_rate: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    entropy: float = 0.0
    progress: float = 1.0  # shaping reward per metre gained towards the goal
    hidden_layer_sizes: tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    seed: int = 0
    # the closed-loop comparison
    study_conditions: tuple[str, ...] = ("cooperative", "aggressive", "distracted")
    study_trials: int = 64
    smoke_study: bool = False  # the study's --smoke trial length (8.8 s)

    @staticmethod
    def smoke() -> Config:
        return Config(
            timesteps=512,
            minutes=1.0,
            round_timesteps=256,
            num_envs=8,
            num_steps=16,
            num_epochs=1,
            num_minibatches=2,
            hidden_layer_sizes=(8,),
            study_conditions=("cooperative",),
            study_trials=2,
            smoke_study=True,
        )


@struct.dataclass
class ShapedReward:
    crowdnav: crowd_env.CrowdNavReward
    progress: jax.Array  # () reward per metre towards the goal


def shaped_reward(transition: crowd_env.Transition, params: crowd_env.EnvParams) -> jax.Array:
    """CrowdNav's reward plus ``progress · (|p_before - goal| - |p_after - goal|)``."""
    base = crowd_env.crowdnav_reward(transition, params.replace(reward=params.reward.crowdnav))
    goal = transition.state.scene.robot_goal
    before = jnp.linalg.norm(transition.previous.world.robot_position - goal)
    after = jnp.linalg.norm(transition.state.world.robot_position - goal)
    return base + params.reward.progress * (before - after)


class RejaxEnv:
    """A gymnax 1.x environment as rejax 0.1 steps it (module docstring)."""

    def __init__(self, env):
        self.env = env

    def step(self, key, state, action, params):
        obs, state, reward, terminated, truncated, info = self.env.step(key, state, action, params)
        return obs, state, reward, terminated | truncated, info

    def reset(self, key, params):
        return self.env.reset(key, params)

    def action_space(self, params):
        return self.env.action_space(params)

    def observation_space(self, params):
        return self.env.observation_space(params)

    @property
    def default_params(self):
        return self.env.default_params

    @property
    def name(self):
        return self.env.name

    def __eq__(self, other):
        return type(other) is type(self) and other.env == self.env

    def __hash__(self):
        return hash((type(self), self.env))


def make_training_env(config: Config):
    reward = ShapedReward(crowd_env.CrowdNavReward(), config.progress)
    env, params = crowd_env.make(
        config.condition, reward=shaped_reward, reward_params=crowd_env.as_arrays(reward)
    )
    return env, params


def make_algorithm(config: Config, env, params) -> PPO:
    return PPO.create(
        env=RejaxEnv(env),
        env_params=params,
        total_timesteps=config.round_timesteps,
        eval_freq=config.round_timesteps,
        skip_initial_evaluation=True,
        num_envs=config.num_envs,
        num_steps=config.num_steps,
        num_epochs=config.num_epochs,
        num_minibatches=config.num_minibatches,
        learning_rate=config.learning_rate,
        gamma=config.gamma,
        gae_lambda=config.gae_lambda,
        ent_coef=config.entropy,
        normalize_observations=True,
        agent_kwargs={
            "hidden_layer_sizes": config.hidden_layer_sizes,
            "activation": config.activation,
        },
    )


def train(config: Config, log=print):
    """Train in rounds until the timestep or time budget; returns the policy's weights, its
    config and the training's record."""
    env, params = make_training_env(config)
    algorithm = make_algorithm(config, env, params)
    train_round = jax.jit(lambda state: algorithm.train(train_state=state))
    state = jax.jit(algorithm.init_state)(jax.random.key(config.seed))
    rounds, start, compile_seconds = [], time.perf_counter(), None
    while True:
        began = time.perf_counter()
        state, (lengths, returns) = jax.block_until_ready(train_round(state))
        seconds = time.perf_counter() - began
        if compile_seconds is None:
            compile_seconds = seconds  # the first round includes the compilation
        steps = int(state.global_step)
        rounds.append(
            {
                "timesteps": steps,
                "seconds": round(seconds, 2),
                "eval_return": float(np.mean(returns)),
                "eval_length": float(np.mean(lengths)),
            }
        )
        log(
            f"ppo round {len(rounds)}: {steps:,} steps, eval return {rounds[-1]['eval_return']:.3f}"
            f", length {rounds[-1]['eval_length']:.0f} ({seconds:.1f} s)"
        )
        if steps >= config.timesteps or time.perf_counter() - start >= 60 * config.minutes:
            break
    policy_config = PolicyConfig(
        config.hidden_layer_sizes,
        config.activation,
        float(params.sim.robot_max_speed),
    )
    weights = PolicyWeights(
        actor=state.actor_ts.params,
        observation_mean=state.obs_rms_state.mean,
        observation_var=state.obs_rms_state.var,
    )
    record = {
        "timesteps": int(state.global_step),
        "training_seconds": round(time.perf_counter() - start, 1),
        "first_round_seconds": round(compile_seconds, 1),
        "rounds": rounds,
        "observation_size": int(env.observation_space(params).shape[0]),
    }
    return policy_config, weights, record


def closed_loop(config: Config, policy_config: PolicyConfig, weights: PolicyWeights) -> dict:
    """The learned policy beside the profile's MPC and the straight-to-goal robot, on the same
    trials of the study's closed loop (cv predictor for all)."""
    profile = get_profile("crowdjax")
    wiring = profile.wiring("cv")
    predictor = get_predictor("cv", **dict(wiring.options))
    base = profile.trial_config("cv", smoke=config.smoke_study)
    arms = {
        "sampling-mpc": (wiring.controller, wiring.weights),
        "straight-to-goal": (get_controller("straight-to-goal"), None),
        "ppo-policy": (
            get_controller("ppo-policy", **dataclasses.asdict(policy_config)),
            weights,
        ),
    }
    results = {}
    for name, (controller, arm_weights) in arms.items():
        arm_weights = controller.weights_type() if arm_weights is None else arm_weights
        trial_config = dataclasses.replace(base, controller=controller)
        metrics = evaluate(
            predictor,
            {},
            config.study_trials,
            list(config.study_conditions),
            stack_weights([arm_weights]),
            trial_config,
            seed=config.seed,
        )
        metrics = jax.device_get(metrics)
        results[name] = {
            condition: {
                "success": float(np.mean(metrics.success[c])),
                "collision": float(np.mean(metrics.collision[c])),
                "timeout": float(np.mean(metrics.timeout[c])),
                "time_to_goal": float(np.nanmean(metrics.time_to_goal[c]))
                if np.any(metrics.success[c])
                else None,
            }
            for c, condition in enumerate(config.study_conditions)
        }
    return results


def commit() -> str:
    try:
        here = Path(__file__).resolve().parent
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, cwd=here)
        return out.stdout.decode().strip() or "unknown"
    except OSError:
        return "unknown"


def train_and_evaluate(config: Config, workdir: Path, log=print) -> dict:
    workdir = Path(workdir)
    policy_config, weights, record = train(config, log)
    info = {
        "observation_size": record["observation_size"],
        "training": {key: value for key, value in record.items() if key != "observation_size"},
        "config": {
            key: list(value) if isinstance(value, tuple) else value
            for key, value in dataclasses.asdict(config).items()
        },
        "commit": commit(),
        "jax": jax.__version__,
    }
    save_policy(workdir, policy_config, weights, info)
    log(f"saved the policy in {workdir}")
    study = closed_loop(config, policy_config, weights)
    (workdir / "results.json").write_text(json.dumps(study, indent=2) + "\n")
    header = f"{'controller':18s} {'condition':12s} success collision timeout time"
    log(header)
    for name, conditions in study.items():
        for condition, row in conditions.items():
            seconds = "-" if row["time_to_goal"] is None else f"{row['time_to_goal']:.1f}"
            log(
                f"{name:18s} {condition:12s} {row['success']:7.2f} {row['collision']:9.2f} "
                f"{row['timeout']:7.2f} {seconds}"
            )
    return study
