"""A user's controller with its own weight type, loaded with ``--plugin tests/plugin_stopgo.py``
(tests/test_sweep_grid.py): the example plugin's stop-and-go robot (``examples/crowdjax_kf``:
straight at the goal, standing still while a predicted person comes within ``stop_distance``)
registered as ``stop-go`` without a default grid, so a sweep must name its fields."""

from __future__ import annotations

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples" / "crowdjax_kf"))

from crowdjax_kf.stop_and_go import StopAndGoConfig, stop_and_go  # noqa: E402

from crowdjax.mpc.controller import Controller, register_controller  # noqa: E402


@register_controller("stop-go")
def _factory(**options) -> Controller:
    return stop_and_go(StopAndGoConfig(**options))._replace(name="stop-go", default_grid=())
