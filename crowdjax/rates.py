"""Trial rates measured on this machine, kept between commands, for a study's time estimate.

Every batched call of a ``crowdjax run``, ``sweep`` or ``dial`` (an "arm": one predictor's
trials, :class:`crowdjax.study.Arm`) ends with its rate after compilation and its compile
time; :class:`RateBook` keeps the latest of each in a JSON file (:func:`rates_path`), under
this machine's description (:func:`machine`) and what the arm's cost depends on (its ``cost``
key: profile, predictor, conditions, trial length, chunk size, devices used). Before a
request starts, :func:`estimate` adds up the arms' times from the book: an estimate from this
machine's last runs of the same arms, not a promise (another load, a checkpoint of another
shape or compiled programs read from the cache change it).
"""

from __future__ import annotations

import json
import os
import platform
from pathlib import Path
from typing import NamedTuple


def rates_path(environ=os.environ) -> Path | None:
    """``$CROWDJAX_RATES``, by default ``~/.cache/crowdjax/rates.json``; None where it is
    ``off`` (or empty)."""
    path = environ.get("CROWDJAX_RATES", os.path.join("~", ".cache", "crowdjax", "rates.json"))
    if path.strip().lower() in ("", "off"):
        return None
    return Path(path).expanduser()


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as lines:
            for line in lines:
                if line.startswith("model name"):
                    return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def machine(cores: int, devices: str) -> str:
    """This machine as rates are kept under: CPU model, ``cores``, JAX version, ``devices`` (e.g.
    ``"2 cpu devices"``)."""
    import jax

    return f"{_cpu_model()}, {cores} cores, jax {jax.__version__}, {devices}"


class Rate(NamedTuple):
    trials_per_second: float  # after compilation
    compile_seconds: float  # as last measured (a compilation cache read, or not)


class RateBook:
    """The rates of one machine in the file ``path`` (None: kept in memory only). A file that
    cannot be read or written is left alone: an estimate is never worth an error."""

    def __init__(self, path: Path | None, machine: str):
        self.path, self.machine = path, machine
        self._all = self._read()

    def _read(self) -> dict:
        if self.path is None:
            return {}
        try:
            document = json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}
        return document if isinstance(document, dict) else {}

    def get(self, cost: str) -> Rate | None:
        entry = self._all.get(self.machine, {}).get(cost)
        try:
            return Rate(float(entry["trials_per_second"]), float(entry["compile_seconds"]))
        except (TypeError, KeyError, ValueError):
            return None

    def record(self, cost: str, rate: Rate) -> None:
        """Keep ``rate`` as the latest of ``cost`` (re-reading the file first, so that commands
        run side by side keep each other's rates)."""
        if self.path is not None:
            self._all = self._read()
        self._all.setdefault(self.machine, {})[cost] = rate._asdict()
        if self.path is None:
            return
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            partial = self.path.with_name(f".{self.path.name}.{os.getpid()}")
            partial.write_text(json.dumps(self._all, indent=1, sort_keys=True) + "\n")
            partial.replace(self.path)
        except OSError:
            pass


class Estimate(NamedTuple):
    seconds: float  # the arms with a rate: compilation and trials
    parts: tuple[tuple[str, float], ...]  # (label, seconds) of each of them
    unknown: tuple[str, ...]  # labels of the arms without one


def estimate(book: RateBook, arms) -> Estimate:
    """The time of ``arms`` (``label, trials, cost``) from ``book``'s rates."""
    parts, unknown = [], []
    for arm in arms:
        rate = book.get(arm.cost)
        if rate is None or rate.trials_per_second <= 0:
            unknown.append(arm.label)
        else:
            parts.append((arm.label, rate.compile_seconds + arm.trials / rate.trials_per_second))
    return Estimate(sum(s for _, s in parts), tuple(parts), tuple(unknown))


def duration(seconds: float) -> str:
    """``42 s``, ``3.5 min``, ``2.1 h``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


def describe_estimate(result: Estimate, trials: int, kept: bool = True) -> str:
    """One line on an :class:`Estimate` of ``trials`` closed-loop trials; ``kept``: whether
    this run's rates are kept in a file for the next (not under ``CROWDJAX_RATES=off``)."""
    if not result.parts:
        return f"{trials:,} trials: no time estimate yet (no earlier run of these arms" + (
            " on this machine; this one's rates are kept for the next)" if kept else ")"
        )
    each = ", ".join(f"{label} {duration(seconds)}" for label, seconds in result.parts)
    if result.unknown:
        return (
            f"{trials:,} trials: at least {duration(result.seconds)} to compile and run ({each}; "
            f"no rate yet for {', '.join(result.unknown)}), from this machine's last runs of them"
        )
    return (
        f"{trials:,} trials: about {duration(result.seconds)} to compile and run ({each}), from "
        "this machine's last runs of them"
    )
