"""Named registries: the one shape of every extension point of crowdjax.

A :class:`Registry` maps a name to a pure function (a factory or a generator) and remembers the
module that registered it. Each extension point has one (predictors in
:mod:`crowdjax.predict.base`, controllers in :mod:`crowdjax.mpc.controller`, conditions in
:mod:`crowdjax.sim.scenarios`, profiles in :mod:`crowdjax.profiles`) and one way to fill it, a
decorator::

    from crowdjax.predict import register

    @register("kf")
    def kalman(num_samples: int = 20, pred_len: int = 12) -> Predictor: ...

A name registered twice is an error naming both modules (a plugin never silently replaces a
built-in or another plugin). Plugins are modules that register names when imported
(:mod:`crowdjax.plugins`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any


class RegistryError(ValueError):
    """A name registered twice (a ``ValueError``: the command line reports it in one line)."""


class Registry:
    """Names of one kind (``kind``, e.g. ``"predictor"``) -> registered values."""

    def __init__(self, kind: str):
        self.kind = kind
        self._entries: dict[str, tuple[Any, str]] = {}

    def add(self, name: str, value: Any, module: str | None = None) -> None:
        """Register ``value`` under ``name`` (``module``: who registered it, for listings)."""
        module = module or getattr(value, "__module__", None) or "?"
        if not isinstance(name, str) or not name.strip() or "," in name:
            raise RegistryError(f"{module}: {self.kind} name {name!r} must be a non-empty name")
        if name in self._entries:
            raise RegistryError(
                f"{self.kind} {name!r} is registered twice: by {self._entries[name][1]} and "
                f"by {module}"
            )
        self._entries[name] = (value, module)

    def decorator(self, name: str) -> Callable[[Any], Any]:
        """``@registry.decorator(name)``: register the decorated function under ``name``."""

        def decorate(value):
            self.add(name, value)
            return value

        return decorate

    def get(self, name: str) -> Any:
        if name not in self._entries:
            raise ValueError(
                f"unknown {self.kind} {name!r}; available: {', '.join(self.names()) or 'none'}"
            )
        return self._entries[name][0]

    def origin(self, name: str) -> str:
        """The module that registered ``name``."""
        self.get(name)
        return self._entries[name][1]

    def names(self) -> list[str]:
        """Registered names, in registration order (built-ins first)."""
        return list(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)
