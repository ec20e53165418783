"""Figures (matplotlib, PNG). The only module that imports matplotlib; takes pandas frames."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from crowdjax.config import DT, GOAL_TOLERANCE, WORKSPACE

PREDICTOR_COLOURS = {
    "cv": "tab:blue",
    "cvn": "tab:orange",
    "sgan-1": "tab:green",
    "sgan-20": "tab:red",
}
SCENE_TITLES = {"eth": "ETH", "hotel": "Hotel", "univ": "Univ", "zara1": "Zara1", "zara2": "Zara2"}


def _colour(name: str, index: int) -> str:
    return PREDICTOR_COLOURS.get(name, f"C{index % 10}")


def _multistep(
    frame,
    path,
    panel: str,
    ylabel: str,
    title: str,
    seconds_per_step: float,
    titles: dict | None = None,
) -> None:
    """Error per future step with its 95 % band: one panel per value of ``panel``, one line per
    predictor. ``frame`` columns: ``<panel>, predictor, step, mean, low, high`` (metres)."""
    panels = list(dict.fromkeys(frame[panel]))
    predictors = list(dict.fromkeys(frame["predictor"]))
    figure, axes = _panels(len(panels), size=(3.3, 3.2))
    for axis, value in zip(axes[0], panels):
        for index, name in enumerate(predictors):
            rows = frame[(frame[panel] == value) & (frame["predictor"] == name)]
            seconds = rows["step"].to_numpy() * seconds_per_step
            colour = _colour(name, index)
            axis.plot(seconds, rows["mean"], color=colour, label=name, lw=1.8)
            axis.fill_between(seconds, rows["low"], rows["high"], color=colour, alpha=0.25, lw=0)
        axis.set_title((titles or {}).get(value, value))
        axis.set_xlabel("prediction time (s)")
        axis.grid(alpha=0.3)
    axes[0, 0].set_ylabel(ylabel)
    axes[0, 0].legend(loc="upper left", fontsize=8)
    _finish(figure, path, title)


def offline_multistep(frame, path, seconds_per_step: float = 0.4) -> None:
    """The paper's Fig. 2: error per future step, one panel per scene, one line per predictor.

    ``frame`` columns: ``scene, predictor, step, mean, low, high`` (metres; min over samples).
    """
    _multistep(
        frame,
        path,
        "scene",
        "displacement error (m)",
        "Offline multistep error on ETH/UCY (min over samples, 95 % CI)",
        seconds_per_step,
        SCENE_TITLES,
    )


# --- simulated conditions (crowdjax.sim) ------------------------------------------------------

_HUMAN_COLOURS = ("tab:red", "tab:blue", "tab:green", "tab:purple", "tab:orange")
_BEHAVIOUR_LABELS = {
    0: "ORCA human",
    1: "straight walker (non-reactive)",
    2: "distracted walker (non-reactive)",
    3: "replayed human",
}


def _path_arrow(axis, path, colour) -> None:
    """An arrowhead half-way along a ``(T, 2)`` path, pointing along the motion."""
    import numpy as np

    if len(path) < 3:
        return
    lengths = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(path, axis=0), axis=1))]
    if lengths[-1] < 1e-6:
        return
    i = int(np.searchsorted(lengths, 0.5 * lengths[-1]))
    i = min(max(i, 1), len(path) - 1)
    axis.annotate(
        "",
        xy=path[i],
        xytext=path[i - 1],
        arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 0, "mutation_scale": 14},
    )


def _draw_track(axis, track, colour, lw, stop, every) -> None:
    """``track (T, 2)``: solid for its first ``stop`` steps with a dot every ``every``, faint after."""
    axis.plot(track[stop:, 0], track[stop:, 1], color=colour, lw=lw * 0.7, alpha=0.25)
    if stop > 0:
        axis.plot(track[: stop + 1, 0], track[: stop + 1, 1], color=colour, lw=lw)
        dots = track[: stop + 1 : every]
        axis.plot(dots[:, 0], dots[:, 1], ".", color=colour, ms=4)
    _path_arrow(axis, track[: stop + 1] if stop > 1 else track, colour)


def _draw_human(axis, trial, j: int, track, end: int, closest: int, every: int, numbered: bool):
    """Human ``j`` of a condition panel: its disc at the start, its path ``track (T + 1, 2)``
    (a distracted walker's return leg drawn a little lower, its turn point marked; any other
    human's goal marked), its start and its dotted circle at the closest approach. Returns its
    legend handle."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    colour = _HUMAN_COLOURS[j % len(_HUMAN_COLOURS)]
    kind = int(trial["human_kind"][j])
    human_radius = float(trial.get("human_radius", 0.3))
    axis.add_patch(Circle(track[0], human_radius, color=colour, alpha=0.2, lw=0))
    if kind == 2:  # outbound and return legs overlap: draw the return a little lower
        turn = trial["turn_point"][j]
        turned = int(np.argmin(np.linalg.norm(track - turn, axis=1)))
        shifted = track.copy()
        shifted[turned:] = shifted[turned:] + np.array([0.0, -0.12])
        _draw_track(axis, shifted[: turned + 1], colour, 1.8, min(end, turned), every)
        _draw_track(axis, shifted[turned:], colour, 1.8, max(end - turned, 0), every)
        axis.plot(*turn, marker="v", color=colour, ms=9, ls="")
        axis.annotate(
            "turns back",
            turn,
            xytext=(-22, 8),
            textcoords="offset points",
            fontsize=8,
            color=colour,
        )
    else:
        _draw_track(axis, track, colour, 1.8, end, every)
        axis.plot(*trial["human_goal"][j], marker="X", color=colour, ms=9, ls="")
    axis.plot(*track[0], "o", color=colour, ms=5)
    axis.add_patch(Circle(track[closest], human_radius, fill=False, color=colour, lw=1.2, ls=":"))
    label = _BEHAVIOUR_LABELS[kind] + (f" {j + 1}" if numbered else "")
    return Line2D([], [], color=colour, lw=1.8, label=label)


def _draw_robot(axis, trial, robot, end: int, closest: int, every: int, dt: float):
    """The robot of a condition panel: its goal (0.3 m success circle), its path ``robot (T + 1,
    2)``, its start and its dotted circle at the closest approach (with the time, ``dt`` s a
    step). Returns its legend handle."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Circle

    robot_radius = float(trial.get("robot_radius", 0.3))
    axis.add_patch(
        Circle(trial["robot_goal"], GOAL_TOLERANCE, fill=False, color="black", lw=0.8, ls="--")
    )
    _draw_track(axis, robot, "black", 2.2, end, every)
    axis.plot(*robot[0], "s", color="black", ms=7)
    axis.plot(*trial["robot_goal"], "*", color="gold", mec="black", ms=16)
    axis.add_patch(Circle(robot[closest], robot_radius, fill=False, color="black", lw=1.2, ls=":"))
    if end:
        axis.annotate(
            f"closest\nt = {closest * dt:.1f} s",
            robot[closest],
            xytext=(14, -18),
            textcoords="offset points",
            fontsize=7.5,
        )
    return Line2D([], [], color="black", lw=2.2, label="robot (straight to goal)")


def _condition_panel(axis, trial, dt: float, workspace) -> None:
    """One panel of :func:`simulated_conditions`: the workspace, every valid human and the
    robot, the trial's outcome as the title, and the panel's legend below it."""
    from matplotlib.patches import Rectangle

    width, height = workspace
    every = max(round(1.0 / dt), 1)
    end = int(trial["end"])
    robot = np.concatenate([trial["robot_start"][None], trial["robot_path"]])
    humans = np.concatenate([trial["human_start"][None], trial["human_paths"]])
    valid = np.asarray(trial["human_valid"], bool)
    distances = np.asarray(trial["min_distance"][:end])
    closest = int(np.argmin(distances)) + 1 if end else 0
    axis.add_patch(Rectangle((0, 0), width, height, fill=False, ls="--", lw=0.8, color="0.6"))
    handles = [
        _draw_human(axis, trial, j, humans[:, j], end, closest, every, valid.sum() > 1)
        for j in np.flatnonzero(valid)
    ]
    handles.append(_draw_robot(axis, trial, robot, end, closest, every, dt))
    minimum = float(distances.min()) if end else float("nan")
    outcome = "reached goal" if trial["success"] else "timeout"
    outcome += f" at {end * dt:.1f} s; closest {minimum:.2f} m"
    outcome += " (collision)" if trial["collided"] else ""
    axis.set_title(f"{trial['name']}\n{outcome}", fontsize=10)
    axis.set_aspect("equal")
    axis.set_xlim(-0.7, width + 0.7)
    axis.set_ylim(-0.7, height + 0.7)
    axis.set_xlabel("x (m)")
    axis.grid(alpha=0.2)
    axis.legend(
        handles=handles,
        loc="upper center",
        bbox_to_anchor=(0.5, -0.11),
        ncol=2,
        fontsize=7.5,
        frameon=False,
    )


def _condition_markers() -> list:
    """The legend of the markers every condition panel shares."""
    from matplotlib.lines import Line2D

    return [
        Line2D([], [], marker="o", color="0.3", ls="", label="human start (disc: radius)"),
        Line2D([], [], marker="X", color="0.3", ls="", label="human goal"),
        Line2D([], [], marker="v", color="0.3", ls="", label="turn point"),
        Line2D([], [], marker="s", color="black", ls="", label="robot start"),
        Line2D(
            [],
            [],
            marker="*",
            color="gold",
            mec="black",
            ms=12,
            ls="",
            label="robot goal (0.3 m success radius)",
        ),
        Line2D([], [], color="0.3", ls=":", label="everyone at the closest approach"),
        Line2D([], [], color="0.3", alpha=0.3, label="after the trial ended"),
    ]


def simulated_conditions(trials, path, dt: float = DT, workspace=WORKSPACE) -> None:
    """One panel per condition of a simulated trial: paths, starts, goals, the robot.

    ``trials``: list of dicts of host arrays, one per condition: ``name``; ``robot_start (2,)``,
    ``robot_path (T, 2)``, ``robot_goal (2,)``, ``human_start (N, 2)``, ``human_paths (T, N, 2)``,
    ``human_valid (N,)``, ``human_kind (N,)`` (``crowdjax.sim.behaviours`` ids),
    ``human_goal (N, 2)``, ``turn_point (N, 2)``, ``min_distance (T,)`` metres, ``end`` (steps
    in the trial), ``success``, ``collided``; optional ``robot_radius``, ``human_radius`` (0.3 m).
    Paths are solid during the trial and faint after it (where the humans would go on); dots mark
    every second; dotted circles show everyone at the robot's closest approach to a human.
    """
    figure, axes = plt.subplots(1, len(trials), figsize=(4.1 * len(trials), 5.9), squeeze=False)
    for axis, trial in zip(axes[0], trials):
        _condition_panel(axis, trial, dt, workspace)
    axes[0, 0].set_ylabel("y (m)")
    figure.legend(
        handles=_condition_markers(), loc="lower center", ncol=4, fontsize=8, frameon=False
    )
    figure.suptitle("Simulated conditions, one trial each (dots every 1 s)", fontsize=11)
    figure.tight_layout(rect=(0, 0.07, 1, 1))
    figure.savefig(path, dpi=130)
    plt.close(figure)


# --- the closed-loop study -------------------------------------------------------------------------


def _panels(count: int, rows: int = 1, size=(3.6, 3.2), sharey=False):
    figure, axes = plt.subplots(
        rows, count, figsize=(size[0] * count, size[1] * rows), squeeze=False, sharey=sharey
    )
    return figure, axes


def _finish(figure, path, title: str) -> None:
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=130)
    plt.close(figure)


def online_multistep(frame, path, seconds_per_step: float = 0.4) -> None:
    """Fig. 3a / Table II middle: online error per future step, one panel per condition.

    ``frame`` columns: ``condition, predictor, step, mean, low, high``.
    """
    _multistep(
        frame,
        path,
        "condition",
        "displacement error (m), min over samples",
        "Online multistep prediction error on the simulated humans (95 % CI)",
        seconds_per_step,
    )


def safety_vs_time(trials, path, time_limit: float) -> None:
    """Fig. 3b / Table II right: Safety against Time to goal per trial, one panel per condition,
    with the 0.5 m Safety line; trials that never reached the goal are crosses at the limit."""
    conditions = list(dict.fromkeys(trials["condition"]))
    predictors = list(dict.fromkeys(trials["predictor"]))
    figure, axes = _panels(len(conditions))
    for axis, condition in zip(axes[0], conditions):
        for index, name in enumerate(predictors):
            rows = trials[(trials.condition == condition) & (trials.predictor == name)]
            done = rows[rows.success]
            failed = rows[~rows.success]
            colour = _colour(name, index)
            axis.scatter(
                done.time_to_goal, done.safety, s=6, alpha=0.35, color=colour, label=name, lw=0
            )
            if len(failed):
                axis.scatter(
                    np.full(len(failed), time_limit),
                    failed.safety,
                    s=14,
                    marker="x",
                    color=colour,
                    alpha=0.6,
                )
        axis.axhline(0.5, color="k", lw=0.8, ls="--")
        axis.set_title(condition)
        axis.set_xlabel("Time to goal (s)")
        axis.grid(alpha=0.3)
    axes[0, 0].set_ylabel("Safety (m)")
    axes[0, 0].legend(fontsize=8, markerscale=2)
    _finish(figure, path, "Safety vs Time to goal, one point per trial (dashed: 0.5 m)")


def error_vs_distance(frame, path, bin_width: float = 0.25) -> None:
    """Fig. 4: mean min-over-samples ADE of each prediction against the robot-human distance
    at prediction time (binned; 95 % percentile-bootstrap bands, which stay inside the errors'
    range, never below 0), one panel per condition."""
    from crowdjax.stats import bootstrap_confidence_interval

    conditions = list(dict.fromkeys(frame["condition"]))
    predictors = list(dict.fromkeys(frame["predictor"]))
    figure, axes = _panels(len(conditions))
    for axis, condition in zip(axes[0], conditions):
        for index, name in enumerate(predictors):
            rows = frame[(frame.condition == condition) & (frame.predictor == name)]
            bins = np.floor(rows["distance"].to_numpy() / bin_width)
            centres, means, lows, highs = [], [], [], []
            for value in np.unique(bins):
                errors = rows["ade"].to_numpy()[bins == value]
                if errors.size < 5:
                    continue
                mean, low, high = bootstrap_confidence_interval(errors, resamples=1000)
                centres.append((value + 0.5) * bin_width)
                means.append(mean), lows.append(low), highs.append(high)
            colour = _colour(name, index)
            axis.plot(centres, means, color=colour, label=name, lw=1.6)
            axis.fill_between(centres, lows, highs, color=colour, alpha=0.25, lw=0)
        axis.set_title(condition)
        axis.set_xlabel("robot-human distance at prediction (m)")
        axis.grid(alpha=0.3)
    axes[0, 0].set_ylabel("ADE of the prediction (m)")
    axes[0, 0].legend(fontsize=8)
    _finish(figure, path, "Prediction error against distance to the robot")


def error_vs_navigation(trials, path) -> None:
    """Fig. 5: per-trial ADE against Safety (top) and Time to goal (bottom), per condition."""
    conditions = list(dict.fromkeys(trials["condition"]))
    predictors = list(dict.fromkeys(trials["predictor"]))
    figure, axes = _panels(len(conditions), rows=2)
    for column, condition in enumerate(conditions):
        for index, name in enumerate(predictors):
            rows = trials[(trials.condition == condition) & (trials.predictor == name)]
            colour = _colour(name, index)
            axes[0, column].scatter(
                rows.ade, rows.safety, s=5, alpha=0.35, color=colour, label=name, lw=0
            )
            axes[1, column].scatter(
                rows.ade, rows.time_to_goal, s=5, alpha=0.35, color=colour, lw=0
            )
        axes[0, column].set_title(condition)
        axes[1, column].set_xlabel("trial ADE (m), min over samples")
        for row in range(2):
            axes[row, column].grid(alpha=0.3)
    axes[0, 0].set_ylabel("Safety (m)")
    axes[1, 0].set_ylabel("Time to goal (s)")
    axes[0, 0].legend(fontsize=8, markerscale=2)
    _finish(figure, path, "Per-trial prediction error against navigation (H3)")


def scene_snapshot(snapshots, path, workspace=WORKSPACE) -> None:
    """Fig. 6: one panel per predictor at the same instant of the same trial: histories (solid),
    predicted samples (faded), the candidate rollouts (grey) and the chosen one (black).

    ``snapshots``: ``{predictor: dict(history (9, A, 2), samples (K, J, A, 2), rollouts
    (C, H, 2), choice int, valid (A,), time float)}``, agent 0 the robot.
    """
    figure, axes = _panels(len(snapshots), size=(3.4, 4.0))
    for axis, (name, shot) in zip(axes[0], snapshots.items()):
        valid = shot["valid"]
        for agent in np.flatnonzero(valid):
            colour = "k" if agent == 0 else f"C{agent}"
            for sample in shot["samples"]:
                line = np.concatenate([shot["history"][-1:, agent], sample[:, agent]])
                axis.plot(line[:, 0], line[:, 1], color=colour, alpha=0.15, lw=0.8)
            axis.plot(
                shot["history"][:, agent, 0],
                shot["history"][:, agent, 1],
                color=colour,
                lw=2,
                ls=":" if agent == 0 else "-",  # the robot's past, apart from its chosen plan
            )
            axis.scatter(
                *shot["history"][-1, agent], color=colour, s=60 if agent == 0 else 40, zorder=3
            )
        for index, rollout in enumerate(shot["rollouts"]):
            chosen = index == shot["choice"]
            axis.plot(
                rollout[:, 0],
                rollout[:, 1],
                color="k" if chosen else "0.6",
                lw=3.0 if chosen else 1.0,
                zorder=4 if chosen else 2,
                label="chosen rollout" if chosen else None,
            )
        axis.set_xlim(-0.8, workspace[0] + 0.8)
        axis.set_ylim(-0.8, workspace[1] + 0.8)
        axis.set_aspect("equal")
        axis.set_title(f"{name}, t = {shot['time']:.1f} s")
        axis.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=7)
    _finish(
        figure,
        path,
        "Histories (robot dotted), predictions (faded), rollouts (grey) and the chosen one (black)",
    )


DISTRIBUTION_METRICS = (
    ("safety", "Safety (m)"),
    ("time_to_goal", "Time to goal (s), successes"),
    ("spl", "SPL"),
)


def navigation_distributions(trials, path, metrics=DISTRIBUTION_METRICS) -> None:
    """Box plots of Safety, Time to goal (successful trials) and SPL: one row per metric, one
    panel per condition, one box per predictor (median, quartiles, whiskers at 1.5 IQR, points
    beyond). A metric the frame lacks is left out; an empty box is a predictor without a
    value (no success)."""
    metrics = [(name, label) for name, label in metrics if name in trials.columns]
    conditions = list(dict.fromkeys(trials["condition"]))
    predictors = list(dict.fromkeys(trials["predictor"]))
    figure, axes = _panels(len(conditions), rows=len(metrics), size=(3.0, 2.6))
    for row, (metric, label) in enumerate(metrics):
        for column, condition in enumerate(conditions):
            axis = axes[row, column]
            values = []
            for name in predictors:
                part = trials[(trials.condition == condition) & (trials.predictor == name)]
                part = part[metric].to_numpy(float)
                values.append(part[np.isfinite(part)])
            boxes = axis.boxplot(values, patch_artist=True, widths=0.6, flierprops={"ms": 2})
            for index, patch in enumerate(boxes["boxes"]):
                patch.set_facecolor(_colour(predictors[index], index))
                patch.set_alpha(0.6)
            if not any(len(v) for v in values):
                axis.text(0.5, 0.5, "no trial has a value", ha="center", transform=axis.transAxes)
            axis.set_xticks(range(1, len(predictors) + 1), predictors, rotation=30, fontsize=7)
            axis.grid(alpha=0.3, axis="y")
            if row == 0:
                axis.set_title(condition)
            if column == 0:
                axis.set_ylabel(label)
    _finish(figure, path, "Per-trial distributions per condition and predictor")


def outcome_rates(rates, path) -> None:
    """Bars of the success, collision and timeout rates per condition (panels) and predictor
    (colours) with their 95 % Wilson intervals (inside ``[0, 1]``). ``rates`` columns:
    ``condition, predictor, outcome, rate, low, high``."""
    conditions = list(dict.fromkeys(rates["condition"]))
    predictors = list(dict.fromkeys(rates["predictor"]))
    outcomes = list(dict.fromkeys(rates["outcome"]))
    width = 0.8 / max(len(predictors), 1)
    figure, axes = _panels(len(conditions), size=(3.4, 3.0), sharey=True)
    for axis, condition in zip(axes[0], conditions):
        for index, name in enumerate(predictors):
            part = rates[(rates.condition == condition) & (rates.predictor == name)]
            part = part.set_index("outcome").reindex(outcomes)
            centres = np.arange(len(outcomes)) - 0.4 + width * (index + 0.5)
            error = np.stack([part["rate"] - part["low"], part["high"] - part["rate"]])
            error = np.clip(np.nan_to_num(error), 0.0, None)  # no bar without trials
            axis.bar(
                centres,
                part["rate"],
                width,
                yerr=error,
                color=_colour(name, index),
                alpha=0.8,
                capsize=2,
                label=name,
            )
        axis.set_xticks(range(len(outcomes)), outcomes)
        axis.set_ylim(0, 1.05)
        axis.set_title(condition)
        axis.grid(alpha=0.3, axis="y")
    axes[0, 0].set_ylabel("rate of trials")
    axes[0, 0].legend(fontsize=7)
    _finish(figure, path, "Outcome rates with 95 % Wilson intervals")


def pareto_front(sweep, path) -> None:
    """Mean Safety against mean Time to goal of every weight setting, one panel per condition,
    one colour per predictor; each predictor's Pareto-optimal settings joined by a line and the
    chosen setting ringed. ``sweep`` columns: ``condition, predictor, weights, safety,
    time_to_goal, pareto, chosen``."""
    conditions = list(dict.fromkeys(sweep["condition"]))
    predictors = list(dict.fromkeys(sweep["predictor"]))
    figure, axes = _panels(len(conditions))
    for axis, condition in zip(axes[0], conditions):
        for index, name in enumerate(predictors):
            rows = sweep[(sweep.condition == condition) & (sweep.predictor == name)]
            colour = _colour(name, index)
            axis.scatter(rows.time_to_goal, rows.safety, s=10, alpha=0.4, color=colour, lw=0)
            front = rows[rows.pareto].sort_values("time_to_goal")
            axis.plot(front.time_to_goal, front.safety, color=colour, lw=1.5, label=name)
            chosen = rows[rows.chosen]
            axis.scatter(
                chosen.time_to_goal,
                chosen.safety,
                s=90,
                facecolors="none",
                edgecolors=colour,
                lw=1.8,
            )
        axis.set_title(condition)
        axis.set_xlabel("mean Time to goal (s)")
        axis.grid(alpha=0.3)
    axes[0, 0].set_ylabel("mean Safety (m)")
    axes[0, 0].legend(fontsize=8)
    _finish(figure, path, "MPC weight sweep: Safety vs Time (lines: Pareto fronts, rings: chosen)")


def training_curves(records, path, title: str = "S-GAN") -> None:
    """S-GAN training: losses (left, log scale) and validation best-of-20 ADE/FDE, joint and
    per-agent (right), by iteration. ``records``: the rows of a run's ``log.jsonl``."""
    from pathlib import Path

    train = [r for r in records if r["kind"] == "train"]
    val = [r for r in records if r["kind"] == "val"]
    figure, (left, right) = plt.subplots(1, 2, figsize=(10, 3.8))
    for name in ("d_loss", "g_adv", "g_l2"):
        left.plot([r["iteration"] for r in train], [r.get(name) for r in train], label=name)
    left.set_xlabel("iteration")
    left.set_ylabel("loss")
    left.set_yscale("log")
    left.legend()
    for name, style in (
        ("val_ade", "-"),
        ("val_fde", "-"),
        ("val_ade_agent", "--"),
        ("val_fde_agent", "--"),
    ):
        label = name.replace("val_", "").replace("_agent", " per-agent")
        right.plot(
            [r["iteration"] for r in val],
            [r[name] for r in val],
            style,
            marker=".",
            label=label + ("" if "agent" in name else " joint"),
        )
    right.set_xlabel("iteration")
    right.set_ylabel("validation best-of-20 (m)")
    right.legend()
    figure.suptitle(title)
    figure.tight_layout()
    path = Path(path)
    temporary = path.with_name(f".{path.stem}.tmp.png")
    figure.savefig(temporary, dpi=90)
    plt.close(figure)
    temporary.replace(path)


# --- the animation of one closed-loop trial (crowdjax.show) -------------------------------------

ANIMATION_SUFFIXES = (".gif", ".mp4")


def check_animation_path(path) -> None:
    """Refuse, before any work, an animation path that cannot be written: a suffix other than
    ``.gif``/``.mp4``, ``.mp4`` without ffmpeg, or a folder that is not writable."""
    import tempfile
    from pathlib import Path

    from matplotlib import animation

    path = Path(path)
    if path.suffix.lower() not in ANIMATION_SUFFIXES:
        raise ValueError(f"--out {path}: the animation is a .gif or an .mp4, not {path.suffix!r}")
    if path.suffix.lower() == ".mp4" and not animation.FFMpegWriter.isAvailable():
        raise ValueError(f"--out {path}: writing .mp4 needs ffmpeg, not found; write a .gif")
    if path.is_dir():
        raise ValueError(f"--out {path} is a folder, not a file")
    folder = next(part for part in path.absolute().parents if part.exists())
    try:  # a file made and removed at once: the only test that holds for every user and mount
        if not folder.is_dir():
            raise NotADirectoryError(f"{folder} is not a folder")
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as error:
        raise ValueError(f"--out {path}: cannot write into {folder} ({error})") from None


def _animation_artists(axis, frames):
    """The artists of one frame, created once and updated per frame (``_animation_update``)."""
    from matplotlib.collections import LineCollection
    from matplotlib.patches import Circle

    num_humans = frames.human_position.shape[1]
    colours = [_HUMAN_COLOURS[i % len(_HUMAN_COLOURS)] for i in range(num_humans)]
    artists = dict(
        candidates=LineCollection([], colors="0.6", linewidths=0.8, zorder=2),
        samples=[
            LineCollection([], colors=colour, linewidths=0.6, alpha=0.35, zorder=2)
            for colour in colours
        ],
    )
    axis.add_collection(artists["candidates"])
    for collection in artists["samples"]:
        axis.add_collection(collection)
    (artists["chosen"],) = axis.plot([], [], color="k", lw=2.2, zorder=5, label="chosen rollout")
    (artists["path"],) = axis.plot([], [], color="k", lw=1.0, ls=":", zorder=3)
    artists["tracks"] = [axis.plot([], [], color=c, lw=1.6, zorder=3)[0] for c in colours]
    artists["humans"] = [
        axis.add_patch(Circle((0, 0), r, color=c, alpha=0.8, zorder=4))
        for c, r in zip(colours, frames.human_radius)
    ]
    artists["robot"] = axis.add_patch(
        Circle((0, 0), frames.robot_radius, facecolor="0.2", edgecolor="k", zorder=6)
    )
    style = dict(transform=axis.transAxes, fontsize=8, va="top", family="monospace")
    artists["clock"] = axis.text(0.02, 0.98, "", **style)
    artists["status"] = axis.text(0.98, 0.98, "", ha="right", fontweight="bold", **style)
    return artists


def _animation_update(artists, frames, f: int) -> None:
    """Set every artist to frame ``f`` of :class:`crowdjax.show.TrialFrames`."""
    robot = frames.robot_position[f]
    artists["robot"].center = tuple(robot)
    artists["path"].set_data(frames.robot_path[f, :, 0], frames.robot_path[f, :, 1])
    visible = frames.human_visible[f]
    for i, (circle, track) in enumerate(zip(artists["humans"], artists["tracks"])):
        circle.center = tuple(frames.human_position[f, i])
        circle.set_visible(bool(visible[i]))
        track.set_data(frames.human_track[f, :, i, 0], frames.human_track[f, :, i, 1])
        track.set_visible(bool(visible[i]))
        shown = bool(visible[i] and frames.has_prediction[f, i])
        artists["samples"][i].set_segments(list(frames.samples[f, :, :, i]) if shown else [])
    choice = int(frames.choice[f])
    if choice >= 0:
        lines = [np.concatenate([robot[None], rollout]) for rollout in frames.rollouts[f]]
        artists["candidates"].set_segments(lines)
        artists["chosen"].set_data(lines[choice][:, 0], lines[choice][:, 1])
    else:
        artists["candidates"].set_segments([])
        artists["chosen"].set_data([], [])
    safety = frames.safety[f]
    shown = f"{safety:+.2f} m" if np.isfinite(safety) else "  -"
    artists["clock"].set_text(f"t = {frames.time[f]:4.1f} s\nSafety so far {shown}")
    status = []
    if frames.success[f]:
        status.append(("success", "tab:green"))
    if frames.collided[f]:
        status.append(("collision", "tab:red"))
    if f == len(frames.time) - 1:
        ending = "tab:green" if frames.outcome == "success" else "tab:red"
        status = [(frames.outcome.replace(" after", "\nafter"), ending)]
    artists["status"].set_text("\n".join(text for text, _ in status))
    artists["status"].set_color(status[-1][1] if status else "k")


def trial_animation(frames, path, fps: float = 10.0, size=(4.4, 5.0), dpi: int = 80) -> None:
    """An animation of one closed-loop trial (:class:`crowdjax.show.TrialFrames`, one frame
    each) drawn on ``frames.extent`` (the dashed workspace only where ``frames.draw_workspace``):
    the static map's walls (thick dark lines, where the scene has them), the robot (dark disc;
    its path dotted) with its goal, each present human (a coloured disc)
    with its recent track and the samples of the latest prediction (thin lines), the
    controller's candidate rollouts (grey) and the chosen one (black), the time, Safety so far
    and success / collision once they happen. ``path``: ``.gif`` (Pillow) or ``.mp4``
    (ffmpeg), written atomically (a temporary file beside it, then renamed); one draw per frame
    (``FuncAnimation`` draws three)."""
    import os
    import tempfile
    from pathlib import Path

    from matplotlib import animation
    from matplotlib.layout_engine import TightLayoutEngine

    path = Path(path)
    check_animation_path(path)
    figure, axis = plt.subplots(figsize=size)
    x_min, y_min, x_max, y_max = frames.extent
    axis.set_xlim(x_min, x_max)
    axis.set_ylim(y_min, y_max)
    axis.set_aspect("equal")
    axis.grid(alpha=0.3)
    if frames.draw_workspace:
        width, height = frames.workspace
        axis.add_patch(plt.Rectangle((0, 0), width, height, fill=False, ls="--", lw=0.8, ec="0.5"))
    for start, end in frames.walls if frames.walls is not None else ():
        axis.plot(*np.stack([start, end]).T, color="0.2", lw=3, solid_capstyle="round", zorder=2)
    axis.plot(*frames.goal, marker="*", color="gold", mec="k", ms=14, zorder=3, label="goal")
    axis.set_title(frames.title, fontsize=9)
    artists = _animation_artists(axis, frames)
    # tight_layout() once, without leaving a layout engine (which would draw twice per frame)
    TightLayoutEngine().execute(figure)
    if path.suffix.lower() == ".mp4":
        writer = animation.FFMpegWriter(fps=fps)
    else:
        writer = animation.PillowWriter(fps=fps)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, partial = tempfile.mkstemp(
        prefix=f".{path.stem}.partial-", suffix=path.suffix, dir=path.parent
    )
    os.close(handle)
    try:
        with writer.saving(figure, partial, dpi):
            for f in range(len(frames.time)):
                _animation_update(artists, frames, f)
                writer.grab_frame()
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(partial, 0o666 & ~umask)  # mkstemp's file is private
        os.replace(partial, path)
    except BaseException:
        Path(partial).unlink(missing_ok=True)
        raise
    finally:
        plt.close(figure)


def dial_curves(frame, path, dial: str = "oracle-blend") -> None:
    """The error dial: per condition (columns), mean Safety (top) and mean Time to goal
    (bottom) against the mean online ADE at the MPC's horizon, with 95 % intervals both ways.
    The dial's levels (``predictor == dial``, labelled by ``level``) are joined by a line with
    markers; every other predictor is a labelled point. ``frame``: :func:`crowdjax.dial.dial_frame`'s
    columns (``condition, predictor, level, ade_mpc, safety, time_to_goal`` and their
    ``_low``/``_high``)."""
    conditions = list(dict.fromkeys(frame["condition"]))
    others = [name for name in dict.fromkeys(frame["predictor"]) if name != dial]
    figure, axes = _panels(len(conditions), rows=2)
    for column, condition in enumerate(conditions):
        rows = frame[frame.condition == condition]
        curve = rows[rows.predictor == dial].sort_values("level")
        for row, metric in enumerate(("safety", "time_to_goal")):
            axis = axes[row, column]

            def bars(part, name, colour, axis=axis, metric=metric):
                x, y = part["ade_mpc"].to_numpy(float), part[metric].to_numpy(float)
                xerr = np.abs(np.stack([x - part["ade_mpc_low"], part["ade_mpc_high"] - x]))
                yerr = np.abs(np.stack([y - part[f"{metric}_low"], part[f"{metric}_high"] - y]))
                axis.errorbar(x, y, xerr=xerr, yerr=yerr, fmt="none", ecolor=colour, alpha=0.4)
                return x, y

            x, y = bars(curve, dial, "k")
            axis.plot(x, y, "-o", color="k", ms=4, lw=1.4, label=f"{dial} (a)")
            for level, xi, yi in zip(curve["level"], x, y):
                axis.annotate(f"{level:g}", (xi, yi), textcoords="offset points", xytext=(4, 4),
                              fontsize=7)  # fmt: skip
            for index, name in enumerate(others):
                part = rows[rows.predictor == name]
                colour = _colour(name, index)
                px, py = bars(part, name, colour)
                axis.scatter(px, py, s=40, color=colour, zorder=3, label=name)
                for xi, yi in zip(px, py):
                    axis.annotate(name, (xi, yi), textcoords="offset points", xytext=(4, -10),
                                  fontsize=7, color=colour)  # fmt: skip
            axis.grid(alpha=0.3)
        axes[0, column].set_title(condition)
        axes[1, column].set_xlabel("online ADE at the MPC horizon (m)")
    axes[0, 0].set_ylabel("mean Safety (m)")
    axes[1, 0].set_ylabel("mean Time to goal (s)")
    axes[0, 0].legend(fontsize=7)
    _finish(figure, path, "The error dial: navigation against online prediction error (95 % CI)")
