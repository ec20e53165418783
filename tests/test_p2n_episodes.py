"""The `released` profile reproduces the authors' released closed loop episode by episode.

Each ``.npz`` of ``../shared/fixtures/p2n_episodes/`` holds episodes of the authors' code
(Pred2Nav's CrowdNav_DSRNN fork, branch ``2d_env``, commit ``01b29a7``, its vecMPC, run
unchanged) recorded at every control step: the scene (robot start and goal, each human's
start, goal, preferred speed and radius) and what happened. Every episode's scene is built
with :func:`crowdjax.sim.scenarios.scene_from_agents` and run through the released profile's
own loop (:func:`crowdjax.rollout.run_trials` with the profile's trial config, world
parameters and weights; S-GAN from the authors' checkpoint, as ``crowdjax.study`` builds it).

An episode is reproduced when

* its outcome is the release's and it ends on the release's step. Conventions differ: the
  release tests the goal on the pre-step state and counts the step in which that check fires
  (with action 0), so ``n_steps`` is one more than the actions that moved the robot and its
  ``time_to_goal`` is ``(n_steps - 1) * 0.1`` s; crowdjax tests the goal after each step and
  counts the steps it took, so its time to goal is ``steps * dt``. The two times are compared
  (equal steps that moved), not the step counts;
* its path length is the release's within 1 cm;
* the robot's position before every step is the release's within 1e-3 m.

CV and S-GAN-1 with every noise vector set to ones are deterministic in both codes: every
episode must be reproduced. CVN draws its rotation angles from NumPy's generator in the
release and from the trial keys here, so a near-tie may break another way: at least 85 % of
its episodes (the release's own CV-against-CVN agreement is 91 %). A file of an unknown
predictor fails: add it to ``PREDICTORS``.

The default run takes the first episodes of every file; ``-m slow`` runs all of them.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from crowdjax.predict import get_predictor
from crowdjax.profiles import get_profile
from crowdjax.rollout import run_trials
from crowdjax.sim.scenarios import scene_from_agents

FIXTURES = Path(__file__).resolve().parents[1].parent / "shared" / "fixtures" / "p2n_episodes"
FILES = sorted(FIXTURES.glob("*.npz")) if FIXTURES.is_dir() else []
# File stem -> (crowdjax predictor, share of episodes that must be reproduced).
PREDICTORS = {"cv": ("cv", 1.0), "cvn": ("cvn", 0.85), "sgan1": ("sgan-1", 1.0)}
DEFAULT_EPISODES = 2  # per file in the default run
POSITION_TOLERANCE = 1e-3  # m, the robot before every step
PATH_TOLERANCE = 0.01  # m, the path length

needs_fixtures = pytest.mark.skipif(
    not FILES, reason=f"the authors' recorded episodes are not here ({FIXTURES})"
)


@dataclasses.dataclass(frozen=True)
class Episode:
    """One episode of crowdjax against the release (metres, seconds)."""

    index: int
    outcome: str  # crowdjax's: success, collision or timeout
    expected_outcome: str
    time_to_goal: float  # s, NaN unless success
    expected_time_to_goal: float
    path_error: float  # |crowdjax path length - release's|
    position_error: float  # max over the steps both ran of the robot's position error

    @property
    def reproduced(self) -> bool:
        same_time = (
            math.isnan(self.time_to_goal) and math.isnan(self.expected_time_to_goal)
        ) or abs(self.time_to_goal - self.expected_time_to_goal) < 1e-6
        return (
            self.outcome == self.expected_outcome
            and same_time
            and self.path_error <= PATH_TOLERANCE
            and self.position_error <= POSITION_TOLERANCE
        )


def _predictor(name: str, profile):
    from crowdjax.request import build_predictor, predictor_params

    checkpoint = None
    if get_predictor(name).needs_checkpoint:
        pytest.importorskip("torch", reason="the authors' S-GAN checkpoint needs torch to load")
        from crowdjax.profiles import released_checkpoint

        try:
            checkpoint = released_checkpoint()
        except FileNotFoundError as error:
            pytest.skip(str(error))
    predictor = build_predictor(name, profile, checkpoint)
    return predictor, predictor_params(predictor, profile, checkpoint, 0)


def _path_length(positions: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(positions, axis=0), axis=-1).sum())


def _goal_heading(profile, name: str):
    """``profile`` with ``name``'s first fan centred on the goal heading (the earlier
    behaviour of crowdjax's released profile)."""
    from crowdjax.mpc.controller import released_mpc

    wiring = profile.wiring(name)
    config = dataclasses.replace(wiring.controller.config, heading_at_rest="goal")
    wiring = dataclasses.replace(wiring, controller=released_mpc(config))
    predictors = tuple((k, wiring if k == name else w) for k, w in profile.predictors)
    return dataclasses.replace(profile, predictors=predictors)


@functools.lru_cache(maxsize=None)
def run_file(path: Path, count: int | None, goal_heading: bool = False) -> tuple[Episode, ...]:
    """The first ``count`` episodes of ``path`` (all of them for None), each run by crowdjax's
    released profile (``goal_heading``: with the first fan around the goal heading) and
    compared with the release (module docstring)."""
    stem = path.stem
    assert stem in PREDICTORS, f"no predictor known for {path.name}: add it to PREDICTORS"
    profile = get_profile("released")
    name = PREDICTORS[stem][0]
    if goal_heading:
        profile = _goal_heading(profile, name)
    predictor, params = _predictor(name, profile)
    config = profile.trial_config(name)
    data = np.load(path)
    total = len(data["n_steps"])
    episodes = range(total if count is None else min(count, total))
    robot_start = np.broadcast_to(data["robot_start"], (total, 2))
    robot_goal = np.broadcast_to(data["robot_goal"], (total, 2))
    built = [
        scene_from_agents(
            robot_start[e],
            robot_goal[e],
            data["human_start"][e],
            data["human_goal"][e],
            data["human_speed"][e],
            config.world,
            human_radii=data["human_radius"][e],
        )
        for e in episodes
    ]
    # The world's radii are one parameter of a batch: one batch per set of radii.
    groups: dict[tuple, list[int]] = {}
    for slot, item in enumerate(built):
        groups.setdefault(tuple(np.asarray(item.human_radius).tolist()), []).append(slot)
    wiring = profile.wiring(name)
    results = {}
    for radii, slots in groups.items():
        scenes = jax.tree.map(lambda *x: jnp.stack(x), *[built[s].scene for s in slots])
        sim = profile.sim.replace(human_radius=jnp.asarray(radii, jnp.float32))
        weights = jax.tree.map(functools.partial(_per_trial, len(slots)), wiring.weights)
        keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(0), i))(
            jnp.asarray([episodes[s] for s in slots])
        )
        record = jax.device_get(
            run_trials(
                keys, scenes, sim, weights, profile.cost, params, predictor=predictor, config=config
            )
        )
        for row, slot in enumerate(slots):
            results[slot] = _compare(data, episodes[slot], record, row, config.world.dt)
    return tuple(results[slot] for slot in range(len(built)))


def _per_trial(count: int, value) -> jax.Array:
    return jnp.full((count,), value, jnp.float32)


def _compare(data, e: int, record, row: int, dt: float) -> Episode:
    world = record.control.world
    steps = int(world.active[row].sum())
    outcome = (
        "success" if record.success[row] else "collision" if record.collided[row] else "timeout"
    )
    moved = int(data["n_steps"][e]) - 1  # the release's last step does not move (docstring)
    ours = np.concatenate([data["robot"][e, :1], world.robot_position[row, :steps]])
    theirs = data["robot"][e, : moved + 1]
    both = min(len(ours), len(theirs))
    return Episode(
        index=e,
        outcome=outcome,
        expected_outcome=str(data["outcome"][e]),
        time_to_goal=steps * dt if outcome == "success" else math.nan,
        expected_time_to_goal=float(data["time_to_goal"][e])
        if str(data["outcome"][e]) == "success"
        else math.nan,
        path_error=abs(_path_length(ours) - _path_length(theirs)),
        position_error=float(np.abs(ours[:both] - theirs[:both]).max()),
    )


def _check(path: Path, episodes: tuple[Episode, ...]) -> None:
    share = PREDICTORS[path.stem][1]
    reproduced = [e for e in episodes if e.reproduced]
    failed = [e for e in episodes if not e.reproduced]
    assert len(reproduced) >= math.ceil(share * len(episodes) - 1e-9), (
        f"{path.name}: {len(reproduced)} of {len(episodes)} episodes reproduced "
        f"(needs {share:.0%}); not: {failed}"
    )


@needs_fixtures
def test_the_fixture_conventions_hold():
    """What the comparison assumes of the recordings: the last step does not move and the
    time to goal is the release's clock before it."""
    for path in FILES:
        data = np.load(path)
        for e, steps in enumerate(data["n_steps"]):
            if str(data["outcome"][e]) != "success":
                continue
            assert data["time_to_goal"][e] == pytest.approx((steps - 1) * 0.1)
            np.testing.assert_array_equal(data["action"][e, steps - 1], 0.0)
            np.testing.assert_array_equal(data["robot"][e, steps], data["robot"][e, steps - 1])


@needs_fixtures
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_released_profile_reproduces_the_first_episodes(path):
    _check(path, run_file(path, DEFAULT_EPISODES))


@needs_fixtures
@pytest.mark.slow
@pytest.mark.parametrize("path", FILES, ids=[p.stem for p in FILES])
def test_released_profile_reproduces_every_episode(path):
    _check(path, run_file(path, None))


@needs_fixtures
def test_one_setting_off_the_release_is_not_reproduced():
    """The comparison can fail: with the first fan of headings centred on the goal (the
    earlier behaviour, ``heading_at_rest="goal"``) instead of heading 0, CV's first command is
    another heading (its lattice is 2.66 degrees off the release's) and the robot's path leaves
    the release's beyond the tolerance."""
    path = FIXTURES / "cv.npz"
    if not path.is_file():
        pytest.skip("cv.npz is not among the fixtures")
    episodes = run_file(path, DEFAULT_EPISODES, goal_heading=True)
    assert not any(e.reproduced for e in episodes)
    assert min(e.position_error for e in episodes) > 10 * POSITION_TOLERANCE
