"""Figures (matplotlib, PNG). The only module that imports matplotlib; takes pandas frames."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PREDICTOR_COLOURS = {"cv": "tab:blue", "cvn": "tab:orange", "sgan-1": "tab:green",
                     "sgan-20": "tab:red"}
SCENE_TITLES = {"eth": "ETH", "hotel": "Hotel", "univ": "Univ", "zara1": "Zara1",
                "zara2": "Zara2"}


def _colour(name: str, index: int) -> str:
    return PREDICTOR_COLOURS.get(name, f"C{index % 10}")


def offline_multistep(frame, path, seconds_per_step: float = 0.4) -> None:
    """The paper's Fig. 2: error per future step, one panel per scene, one line per predictor.

    ``frame`` columns: ``scene, predictor, step, mean, low, high`` (metres; min over samples).
    """
    scenes = list(dict.fromkeys(frame["scene"]))
    predictors = list(dict.fromkeys(frame["predictor"]))
    figure, axes = plt.subplots(1, len(scenes), figsize=(3.2 * len(scenes), 3.2), sharey=False,
                                squeeze=False)
    for axis, scene in zip(axes[0], scenes):
        for index, name in enumerate(predictors):
            rows = frame[(frame["scene"] == scene) & (frame["predictor"] == name)]
            seconds = rows["step"].to_numpy() * seconds_per_step
            colour = _colour(name, index)
            axis.plot(seconds, rows["mean"], color=colour, label=name, lw=1.8)
            axis.fill_between(seconds, rows["low"], rows["high"], color=colour, alpha=0.25, lw=0)
        axis.set_title(SCENE_TITLES.get(scene, scene))
        axis.set_xlabel("prediction time (s)")
        axis.grid(alpha=0.3)
    axes[0, 0].set_ylabel("displacement error (m)")
    axes[0, -1].legend(loc="upper left", fontsize=8)
    figure.suptitle("Offline multistep error on ETH/UCY (min over samples, 95 % CI)", fontsize=10)
    figure.tight_layout()
    figure.savefig(path, dpi=130)
    plt.close(figure)
