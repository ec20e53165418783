"""Plugins: a user's modules that fill the registries before a command checks its arguments.

A plugin is any importable module (or a ``.py`` file) whose import registers names: predictors
(:func:`crowdjax.predict.register`), controllers (:func:`crowdjax.mpc.controller.
register_controller`), conditions (:func:`crowdjax.sim.scenarios.register_condition`) and
profiles (:func:`crowdjax.profiles.register_profile`). Every command takes ``--plugin MODULE``
(repeatable); an installed package declares its plugins in the entry-point group
``crowdjax.plugins`` (``[project.entry-points."crowdjax.plugins"] name = "package.module"`` in
its ``pyproject.toml``), and they load with every command. A plugin that fails to import, or
registers a name that is already taken, is a :class:`PluginError` naming it.
"""

from __future__ import annotations

import importlib
import importlib.metadata
import importlib.util
import sys
from pathlib import Path

ENTRY_POINT_GROUP = "crowdjax.plugins"


class PluginError(ValueError):
    """A plugin that cannot be loaded (one line: the plugin and the error)."""


def _import(module: str) -> None:
    path = Path(module)
    if module.endswith(".py"):
        if not path.is_file():
            raise FileNotFoundError(f"no such file {module}")
        name = f"crowdjax_plugin_{path.stem}"
        if name in sys.modules:
            return
        spec = importlib.util.spec_from_file_location(name, path)
        loaded = importlib.util.module_from_spec(spec)
        sys.modules[name] = loaded
        try:
            spec.loader.exec_module(loaded)
        except BaseException:
            del sys.modules[name]
            raise
    else:
        importlib.import_module(module)


def _describe(error: BaseException) -> str:
    text = " ".join(str(error).split())
    return f"{type(error).__name__}: {text}" if text else type(error).__name__


def load_plugin(module: str) -> None:
    """Import ``module`` (a dotted module name or a ``.py`` file) once, so that it registers
    its names; any error is a :class:`PluginError` naming the module."""
    import crowdjax.mpc.controller  # noqa: F401  (the built-ins are registered first)
    import crowdjax.predict  # noqa: F401
    import crowdjax.profiles  # noqa: F401

    try:
        _import(module)
    except Exception as error:  # whatever the plugin raised: one line, before any work
        raise PluginError(f"plugin {module}: {_describe(error)}") from None


def entry_point_plugins() -> list[importlib.metadata.EntryPoint]:
    """The plugins installed packages declare (entry-point group ``crowdjax.plugins``)."""
    return list(importlib.metadata.entry_points(group=ENTRY_POINT_GROUP))


def load_plugins(modules: list[str] | tuple[str, ...] = (), entry_points: bool = True) -> None:
    """Load the installed packages' plugins (``entry_points``), then ``modules``."""
    if entry_points:
        for point in entry_point_plugins():
            load_plugin(point.value.partition(":")[0])
    for module in modules:
        load_plugin(module)


def registered() -> list[tuple[str, str, str]]:
    """``(kind, name, module)`` of every registered predictor, controller, profile and
    condition, built-ins first."""
    from crowdjax.mpc.controller import CONTROLLERS
    from crowdjax.predict import PREDICTORS
    from crowdjax.profiles import PROFILES
    from crowdjax.sim.scenarios import CONDITION_REGISTRY

    rows = []
    for kind, registry in (
        ("predictor", PREDICTORS),
        ("controller", CONTROLLERS),
        ("profile", PROFILES),
        ("condition", CONDITION_REGISTRY),
    ):
        rows.extend((kind, name, registry.origin(name)) for name in registry.names())
    return rows
