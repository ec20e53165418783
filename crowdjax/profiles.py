"""Profiles: one named, complete description of a study, as data.

A profile fixes everything a study's numbers depend on: the world and its trial rules
(:class:`~crowdjax.config.WorldConfig`, :class:`~crowdjax.config.SimParams`), the scene
distribution (:class:`~crowdjax.config.ScenarioParams`), the prediction cadence and
history, and for every predictor how it is built, which controller it drives and with which
weights (:class:`Wiring`). The closed loop (:mod:`crowdjax.rollout`) reads only these configs and
parameter pytrees: adding a profile never touches it. :func:`differences` lists every value in
which two profiles differ (the table of the README and of every report is generated from it).

* ``crowdjax``: this package's study, following the paper's text where it is explicit: 10
  rollouts of 10 x 0.1 s around the goal heading, the cost ``a_g J_g + mean_m[a_d J_d + a_p J_p
  + a_c J_c]`` (:mod:`crowdjax.mpc.costs`), a prediction every 0.4 s, ORCA humans of radius
  0.3 m, collisions recorded and the trial going on, 30 s time limit, our S-GAN checkpoints.
* ``released``: the authors' released MPC and simulation rules (Pred2Nav, read from its source):
  the released cost (:mod:`crowdjax.mpc.released`: goal, obstacle, winding, and for S-GAN the
  deviation cost), rollouts of 6 x 0.2 s around the current heading (10 for CV/CVN, 20 for
  S-GAN; heading 0 at rest), a prediction every control step, CV and CVN from the humans'
  current velocities, CrowdNav's ORCA humans (radius 0.2 m, 0.16 m of ORCA margin, a preferred
  velocity of 1 m/s capped at their 0.8 m/s, the robot seen at its current velocity), a
  collision ending the trial, a 49 s time limit, start/goal jitter 0.5 m, CVN with one
  0.1-degree angle per sample rotating about the origin, S-GAN-1 as the noise-of-ones mode,
  S-GAN with 4 prediction steps from the authors' checkpoint and the release's growing
  history. It reproduces the authors' recorded episodes step for step (:data:`RELEASED_PARITY`).

Where the paper's text and the released code disagree (rollout steps, headings around the goal
or the current heading), ``crowdjax`` follows the text and ``released`` the code; a controlled
run that changes one of them is ``dataclasses.replace`` of a profile (see ``experiments/``).
"""

from __future__ import annotations

import dataclasses
import inspect
import math
import os
from pathlib import Path
from typing import Any

from crowdjax.config import (
    HUMAN_SPEED,
    CostParams,
    MpcConfig,
    MpcWeights,
    OrcaParams,
    ReleasedMpcConfig,
    ScenarioParams,
    SimParams,
    WorldConfig,
)
from crowdjax.mpc.controller import Controller, sampling_mpc
from crowdjax.predict import PREDICTORS
from crowdjax.registry import Registry
from crowdjax.rollout import TrialConfig

PACKAGE = Path(__file__).resolve().parent
REPOSITORY = PACKAGE.parent

# The authors' S-GAN generator (not redistributed with crowdjax).
RELEASED_CHECKPOINT_NAME = "sgan.pt"
RELEASED_CHECKPOINT_SHA256 = "453fe890d3c2f7989f710077d367dd65b9708e2704361f1f8a9dc4c0f148c6b1"
RELEASED_CHECKPOINT_SOURCE = (
    "GitHub sriyash421/Pred2Nav, crowd_nav/policy/vecMPC/predictors/checkpoints/sgan.pt"
)
RELEASED_CHECKPOINT_VARIABLE = "CROWDJAX_RELEASED_CHECKPOINT"  # its path, where --checkpoint is not
# How close the released profile is to the authors' code, episode by episode (the parity test).
RELEASED_PARITY = (
    "Episode parity with the authors' code: `tests/test_p2n_episodes.py` runs the episodes "
    "recorded step by step from their released loop (the project's `p2n_episodes` fixtures: 20 "
    "each of CV, CVN and noise-of-ones S-GAN-1; CrowdNav_DSRNN branch `2d_env`, commit "
    "`01b29a7`) through this profile. CV and S-GAN-1 end all 20 episodes on the release's step "
    "(the same time to goal), the robot within 3e-6 m of the release's position at every step; "
    "CVN, whose angles are random in both codes, 19 of 20 (the test asks 85 %). The released "
    "observation noise is off here as in those episodes (it is broken in the release)."
)


@dataclasses.dataclass(frozen=True)
class Wiring:
    """How one predictor runs in a profile: its factory options, its controller, its weights."""

    options: tuple[tuple[str, Any], ...] = ()  # keyword arguments of ``get_predictor``
    controller: Controller = dataclasses.field(default_factory=sampling_mpc)
    weights: Any = dataclasses.field(default_factory=MpcWeights)  # the committed setting


@dataclasses.dataclass(frozen=True)
class Profile:
    """A named study (module docstring). Frozen; derive variants with ``dataclasses.replace``."""

    name: str
    summary: str
    world: WorldConfig
    scenario: ScenarioParams
    sim: SimParams
    cost: CostParams
    predictors: tuple[tuple[str, Wiring], ...]
    steps_per_prediction: int = 4  # control steps between predictions
    history_stride: int = 4  # control steps per history step (0.4 s)
    history_length: int = 9  # positions fed to the predictor
    checkpoint: str = "crowdjax"  # "crowdjax" (checkpoints/sgan_eth) or "released" (authors')
    smoke_seconds: float = 8.8  # trial length of --smoke runs
    # What a reader of a report must know of the profile (e.g. how close it is to a reference);
    # printed in every report, not a setting (left out of :func:`differences`).
    notes: tuple[str, ...] = ()
    # The wiring of a registered predictor the profile does not list (a plugin's, an oracle):
    # its controller and weights, and the factory options the profile's cadence needs (passed
    # where the factory takes them, :func:`factory_options`). None: only listed ones run.
    default_wiring: Wiring | None = None

    def wiring(self, predictor: str) -> Wiring:
        """How ``predictor`` runs here: as listed, else the default wiring (a registered
        predictor the profile does not list)."""
        table = dict(self.predictors)
        if predictor in table:
            return table[predictor]
        if predictor in PREDICTORS and self.default_wiring is not None:
            options = factory_options(PREDICTORS.get(predictor), self.default_wiring.options)
            return dataclasses.replace(self.default_wiring, options=options)
        raise ValueError(
            f"unknown predictor {predictor!r} in profile {self.name!r}; available: "
            f"{', '.join(table)}" + (", or any registered predictor" if self.default_wiring else "")
        )

    def listed(self, predictor: str) -> bool:
        """Whether the profile wires ``predictor`` itself (not by its default wiring)."""
        return predictor in dict(self.predictors)

    def with_controller(self, controller: Controller, weights: Any = None) -> Profile:
        """The profile with every predictor (listed or not) driving ``controller`` with
        ``weights`` (default: the controller's own, ``controller.weights_type()``); the
        predictors' factory options stay the profile's."""
        weights = controller.weights_type() if weights is None else weights
        predictors = tuple(
            (name, dataclasses.replace(w, controller=controller, weights=weights))
            for name, w in self.predictors
        )
        default = self.default_wiring or Wiring()
        default = dataclasses.replace(default, controller=controller, weights=weights)
        return dataclasses.replace(self, predictors=predictors, default_wiring=default)

    def score_window(self) -> float:
        """The fastest possible trial (s): straight to the goal at the robot's top speed."""
        distance = math.hypot(float(self.scenario.width), float(self.scenario.height))
        reach = distance - float(self.sim.goal_tolerance)
        return math.floor(reach / float(self.sim.robot_max_speed) / self.world.dt) * self.world.dt

    def trial_config(self, predictor: str, smoke: bool = False) -> TrialConfig:
        world = self.world
        if smoke:
            steps = round(self.smoke_seconds / world.dt)
            steps -= steps % self.steps_per_prediction
            world = dataclasses.replace(world, num_steps=steps)
        return TrialConfig(
            world=world,
            controller=self.wiring(predictor).controller,
            steps_per_prediction=self.steps_per_prediction,
            history_stride=self.history_stride,
            history_length=self.history_length,
            score_window=self.score_window(),
        )


def factory_options(factory, options: tuple[tuple[str, Any], ...]) -> tuple[tuple[str, Any], ...]:
    """The ``options`` a predictor factory takes (all of them where it takes ``**options``): a
    profile's default options (e.g. ``pred_len``) reach the factories that have them."""
    try:
        parameters = inspect.signature(factory).parameters.values()
    except (TypeError, ValueError):
        return options
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters):
        return options
    names = {p.name for p in parameters}
    return tuple((key, value) for key, value in options if key in names)


def _crowdjax_weights() -> dict[str, MpcWeights]:
    import json

    chosen = json.loads((PACKAGE / "weights.json").read_text())["chosen"]
    return {name: MpcWeights(**values) for name, values in chosen.items()}


def crowdjax_profile() -> Profile:
    weights = _crowdjax_weights()
    mpc = sampling_mpc(MpcConfig())
    return Profile(
        name="crowdjax",
        summary="this package's MPC and ORCA world, the paper's text where it is explicit",
        world=WorldConfig(max_humans=3, num_steps=300),
        scenario=ScenarioParams(),
        sim=SimParams(),
        cost=CostParams(),
        predictors=(
            ("cv", Wiring((), mpc, weights["cv"])),
            ("cvn", Wiring((), mpc, weights["cvn"])),
            ("sgan-1", Wiring((), mpc, weights["sgan-1"])),
            ("sgan-20", Wiring((), mpc, weights["sgan-20"])),
        ),
        # Another predictor: the same MPC with the weights swept for CV (the baseline).
        default_wiring=Wiring((), mpc, weights["cv"]),
    )


def released_profile() -> Profile:
    """The authors' released loop (module docstring). Four behaviours of the release make it
    reproduce the release's episodes, not only its distribution (each a named option, so that
    a controlled run can switch it back; the earlier value in brackets); read from
    Pred2Nav's CrowdNav_DSRNN fork, branch ``2d_env``, commit ``01b29a7``:

    * the first heading: ``ReleasedMpcConfig.heading_at_rest="zero"`` (``"goal"``): a robot at
      rest has heading ``arctan2(0, 0) = 0`` (``crowd_sim/envs/utils/state.py``) and vecMPC's
      first ``sim_heading`` is it (``crowd_nav/policy/vecMPC/controller.py``), so the first fan
      is centred on 0 and every later heading stays on that 18-degree lattice;
    * CV and CVN velocities: ``velocity="current"`` (``"displacement"``, the last 0.4 s):
      each human's current velocity (``vecMPC/predictors/cv.py``, ``trajectory[-1, 1:, 2:4]``),
      and CVN's ``rotate_about="origin"`` (``"agent"``): ``cv_noise.py`` rotates the predicted
      positions about the world origin;
    * ORCA humans' preferred velocity: ``SimParams.seeker_speed=1.0`` (None: their 0.8 m/s):
      towards the goal at 1 m/s beyond 1 m from it, the vector itself within
      (``crowd_nav/policy/orca.py``), their ORCA maximum speed staying v_pref 0.8 m/s;
    * S-GAN's growing history: ``first_step="origin"`` (``"zero"``): true displacements only,
      and a zero position in front of a single observed one (``vecMPC/predictors/sgan.py``,
      ``create_input``).
    """
    from crowdjax.mpc.controller import released_mpc
    from crowdjax.mpc.released import ReleasedWeights

    # The first fan of headings is centred on heading 0 (a robot at rest, arctan2(0, 0)).
    few = released_mpc(
        ReleasedMpcConfig(num_headings=10, use_deviation=False, heading_at_rest="zero")
    )
    many = released_mpc(
        ReleasedMpcConfig(num_headings=20, use_deviation=True, heading_at_rest="zero")
    )
    weights = ReleasedWeights()
    pred_len = math.ceil(1.2 / 0.4) + 1  # the authors' closed-loop S-GAN horizon (steps)
    # CV and CVN extrapolate the simulator's current velocities; CVN rotates about (0, 0).
    current = (("pred_len", pred_len), ("velocity", "current"))
    # S-GAN's growing history: true displacements, a zero position before a single one.
    sgan = (("pred_len", pred_len), ("first_step", "origin"))
    return Profile(
        name="released",
        summary="the authors' released MPC (Pred2Nav) and CrowdNav simulation rules",
        world=WorldConfig(
            max_humans=3, num_steps=490, end_on_collision=True, robot_seen_velocity="current"
        ),
        scenario=ScenarioParams(start_jitter=0.5, goal_jitter=0.5, speed_jitter=0.0),
        sim=SimParams(
            orca=OrcaParams(max_speed=HUMAN_SPEED),  # CrowdNav's v_pref
            human_radius=0.2,
            orca_margin=0.16,
            arrival_time=1.0,
            seeker_speed=1.0,  # CrowdNav's unit preferred velocity, capped at v_pref by ORCA
        ),
        cost=CostParams(),  # unused: the released cost's scales are in its weights
        predictors=(
            ("cv", Wiring(current, few, weights)),
            (
                "cvn",
                Wiring(
                    (
                        *current,
                        ("angle_std_degrees", 0.1),
                        ("angle_per", "sample"),
                        ("rotate_about", "origin"),
                    ),
                    few,
                    weights,
                ),
            ),
            ("sgan-1", Wiring((*sgan, ("noise", "ones")), many, weights)),
            ("sgan-20", Wiring(sgan, many, weights)),
        ),
        steps_per_prediction=1,
        checkpoint="released",
        notes=(RELEASED_PARITY,),
        # Another predictor: CV's MPC (10 headings, no deviation cost) and 4 prediction steps.
        default_wiring=Wiring((("pred_len", pred_len),), few, weights),
    )


PROFILES = Registry("profile")  # name -> factory() -> Profile


def register_profile(name: str):
    """Decorator: register a factory ``factory() -> Profile`` under ``name`` (the profile's
    own ``name`` should be the same)."""
    return PROFILES.decorator(name)


register_profile("crowdjax")(crowdjax_profile)
register_profile("released")(released_profile)


def profiles() -> list[str]:
    """Names of the registered profiles."""
    return PROFILES.names()


def get_profile(name: str) -> Profile:
    return PROFILES.get(name)()


def released_checkpoint(environ=os.environ) -> str:
    """The authors' checkpoint: the file ``$CROWDJAX_RELEASED_CHECKPOINT`` names, else a clear
    error saying what it is, where it is published and how to pass it."""
    path = environ.get(RELEASED_CHECKPOINT_VARIABLE, "").strip()
    if path and Path(path).is_file():
        return path
    where = f"{RELEASED_CHECKPOINT_VARIABLE}={path} is not a file; " if path else ""
    raise FileNotFoundError(
        f"{where}the released profile runs S-GAN from the authors' checkpoint "
        f"{RELEASED_CHECKPOINT_NAME} (sha256 {RELEASED_CHECKPOINT_SHA256[:12]}..., published in "
        f"{RELEASED_CHECKPOINT_SOURCE}); pass --checkpoint PATH/sgan.pt or set "
        f"{RELEASED_CHECKPOINT_VARIABLE}=PATH/sgan.pt"
    )


# --- the differences between profiles -----------------------------------------------------------


def compact(value) -> str:
    """``name=value ...`` of a config or pytree dataclass, on one line (``str`` of anything
    else, e.g. a plugin controller's own config)."""
    if not dataclasses.is_dataclass(value) or isinstance(value, type):
        return " ".join(str(value).split())
    parts = []
    for field in dataclasses.fields(value):
        item = getattr(value, field.name)
        if hasattr(item, "item") and getattr(item, "shape", None) == ():
            item = item.item()
        parts.append(
            f"{field.name}={item:.4g}" if isinstance(item, float) else f"{field.name}={item}"
        )
    return " ".join(parts)


def _flatten(value, prefix: str, out: dict) -> None:
    if isinstance(value, Wiring):
        out[f"{prefix}.options"] = " ".join(f"{k}={v}" for k, v in value.options) or "defaults"
        out[f"{prefix}.controller"] = (
            f"{value.controller.name}: {compact(value.controller.config)}"
        )
        out[f"{prefix}.weights"] = compact(value.weights)
    elif dataclasses.is_dataclass(value) and not isinstance(value, type):
        for field in dataclasses.fields(value):
            _flatten(getattr(value, field.name), f"{prefix}.{field.name}", out)
    elif (
        isinstance(value, tuple)
        and value
        and all(
            isinstance(item, tuple) and len(item) == 2 and isinstance(item[0], str)
            for item in value
        )
    ):
        for key, item in value:
            _flatten(item, f"{prefix}.{key}", out)
    else:
        if hasattr(value, "item") and getattr(value, "shape", None) == ():
            value = value.item()
        if isinstance(value, float):
            value = f"{value:.4g}"
        out[prefix] = str(value)


def describe(profile: Profile) -> dict[str, str]:
    """Every value of a profile as ``dotted.name -> text`` (name and summary left out)."""
    out: dict[str, str] = {}
    for field in dataclasses.fields(profile):
        if field.name in ("name", "summary", "notes"):
            continue
        _flatten(getattr(profile, field.name), field.name, out)
    out["score_window"] = f"{profile.score_window():.4g}"
    return out


def differences(profiles: list[Profile]) -> list[dict[str, str]]:
    """Rows ``{"setting": name, profile.name: value, ...}`` where the profiles differ (a value a
    profile does not have reads "-")."""
    described = [describe(p) for p in profiles]
    keys = list(dict.fromkeys(k for d in described for k in d))
    rows = []
    for key in keys:
        values = [d.get(key, "-") for d in described]
        if len(set(values)) > 1:
            rows.append({"setting": key, **{p.name: v for p, v in zip(profiles, values)}})
    return rows


def differences_markdown(profiles: list[Profile] | None = None) -> str:
    """:func:`differences` as a Markdown table (every profile by default)."""
    profiles = profiles or [get_profile(name) for name in PROFILES.names()]
    rows = differences(profiles)
    header = "| setting | " + " | ".join(p.name for p in profiles) + " |"
    rule = "|---" * (len(profiles) + 1) + "|"
    lines = [header, rule]
    for row in rows:
        cells = [row["setting"]] + [row[p.name].replace("|", "/") for p in profiles]
        lines.append(
            "| " + " | ".join(f"`{c}`" if i == 0 else c for i, c in enumerate(cells)) + " |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # the README's table: python -m crowdjax.profiles
    print(differences_markdown(), end="")
