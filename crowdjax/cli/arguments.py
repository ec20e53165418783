"""The command line's argument checks, written once: every option is checked by its argparse
``type`` before any work starts, so a bad input is one line on stderr,
``crowdjax COMMAND: error: argument --OPTION: ...``, with exit code 2.

Names (predictors, conditions, profiles, controllers) are checked against the registries when
the argument is read, after the plugins have loaded (:mod:`crowdjax.plugins`).
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

SEED_MAX = 2**32 - 1  # seeds are uint32 (jax.random.key)


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose errors are one line (no usage block); subcommands inherit it."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def csv_list(text: str) -> list[str]:
    return [item.strip() for item in text.split(",") if item.strip()]


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None


def _float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return value


def positive_int(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 1")
    return value


def non_negative_int(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer >= 0")
    return value


def seed(text: str) -> int:
    value = _integer(text)
    if not 0 <= value <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{text!r} must be an integer in 0..{SEED_MAX}")
    return value


def positive_float(text: str) -> float:
    value = _float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number > 0")
    return value


def bounded_float(low: float, high: float):
    """A finite number in ``(low, high]``."""

    def parse(text: str) -> float:
        value = _float(text)
        if not low < value <= high:
            raise argparse.ArgumentTypeError(f"{text!r} must be a number in ({low:g}, {high:g}]")
        return value

    return parse


def number_list(text: str) -> list[float]:
    """Comma-separated finite numbers >= 0, at least one, none twice (a repeated grid value or
    dial level would run the same trials twice and count them as more)."""
    items = csv_list(text)
    if not items:
        raise argparse.ArgumentTypeError(f"{text!r} holds no value")
    values = [_float(item) for item in items]
    if min(values) < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: values must be >= 0")
    if len(set(values)) != len(values):
        raise argparse.ArgumentTypeError(f"{text!r} holds a value twice")
    return values


def grid_item(text: str) -> str:
    """``FIELD=V1,V2,...`` with a field name and finite values >= 0 (returned unchanged)."""
    field, _, values = text.partition("=")
    if not field.strip() or not values:
        raise argparse.ArgumentTypeError(f"expected FIELD=V1,V2,..., got {text!r}")
    number_list(values)
    return text


def names(choices, what: str):
    """Comma-separated names from ``choices`` (a sequence, or a function giving one), at least
    one, none twice."""

    def parse(text: str) -> list[str]:
        known = list(choices() if callable(choices) else choices)
        items = csv_list(text)
        if not items:
            raise argparse.ArgumentTypeError(f"{text!r} names no {what}")
        unknown = [item for item in items if item not in known]
        if unknown:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {unknown[0]!r}; choose from {', '.join(known)}"
            )
        if len(set(items)) != len(items):
            raise argparse.ArgumentTypeError(f"{text!r} names a {what} twice")
        return items

    return parse


def predictor_names() -> list[str]:
    from crowdjax.predict import available

    return available()


def condition_names() -> list[str]:
    from crowdjax.sim.scenarios import condition_names

    return condition_names()


def profile_names() -> list[str]:
    from crowdjax.profiles import profiles

    return profiles()


def controller_names() -> list[str]:
    from crowdjax.mpc.controller import controllers

    return controllers()


def one_name(choices, what: str):
    """One name from ``choices`` (a function giving them: the registry, read when the argument
    is checked, after the plugins have loaded)."""

    def parse(text: str) -> str:
        known = list(choices())
        name = text.strip()
        if name not in known:
            raise argparse.ArgumentTypeError(
                f"unknown {what} {name!r}; choose from {', '.join(known)}"
            )
        return name

    return parse


def scene_file(text: str) -> str:
    """A scene file (CSV, :mod:`crowdjax.episodes`): it must exist; its content is checked
    before any work."""
    path = Path(text)
    if not path.is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: no such file")
    return text


def offline_predictor_names() -> list[str]:
    """The predictors that predict from histories alone (the oracles need a closed loop)."""
    return [name for name in predictor_names() if not name.startswith("oracle")]


def _no_file_in_the_way(path: Path, text: str) -> None:
    for part in [path, *path.parents]:
        if part.exists() and not part.is_dir():
            where = "is an existing file" if part == path else f"is inside the file {part}"
            raise argparse.ArgumentTypeError(f"{text!r} {where}, not a folder")


def out_dir(text: str) -> str:
    """An output folder: absent or a folder, with no file in the way."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    _no_file_in_the_way(Path(text), text)
    return text


def out_file(text: str) -> str:
    """An output file: not a folder, its folder absent or a folder."""
    if not text.strip():
        raise argparse.ArgumentTypeError("empty path")
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a folder, not a file")
    _no_file_in_the_way(path.parent, text)
    return text


def existing_file(text: str) -> str:
    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"{text!r}: no such file")
    return text


def data_folder(text: str) -> str:
    if not Path(text).is_dir():
        raise argparse.ArgumentTypeError(f"ETH/UCY directory not found: {text}")
    return text


def weights_setting(text: str):
    from crowdjax.config import MpcWeights

    values = csv_list(text)
    try:
        numbers = [float(v) for v in values]
    except ValueError:
        numbers = []
    if len(numbers) != 4:
        raise argparse.ArgumentTypeError(f"expected four numbers a_g,a_d,a_p,a_c, got {text!r}")
    if not all(math.isfinite(v) and v >= 0 for v in numbers):
        raise argparse.ArgumentTypeError(
            f"a_g,a_d,a_p,a_c must be finite numbers >= 0, got {text!r}"
        )
    return MpcWeights(*numbers)


def number(text: str, option: str) -> float:
    import math

    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{option}: {text!r} is not a number") from None
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{option}: {text!r} must be a finite number >= 0")
    return value


def plugin_arguments(argv: list[str]) -> list[str]:
    """The ``--plugin MODULE`` (or ``--plugin=MODULE``) values of a command line, read before
    the parser is built: a plugin's names are known when the arguments are checked."""
    found = []
    for index, item in enumerate(argv):
        if item == "--plugin" and index + 1 < len(argv):
            found.append(argv[index + 1])
        elif item.startswith("--plugin="):
            found.append(item.partition("=")[2])
    return found


def negative_values(argv: list[str]) -> list[str]:
    """``--option -1,2`` as ``--option=-1,2``: argparse takes a value that starts with ``-``
    (and is not a plain number) for an option, so that the validator would never say what is
    wrong with it (``--weights -1,1,0,1``: "expected one argument")."""
    out: list[str] = []
    for item in argv:
        if out and out[-1].startswith("--") and "=" not in out[-1] and item[:2] in NEGATIVE:
            out[-1] = f"{out[-1]}={item}"
        else:
            out.append(item)
    return out


NEGATIVE = tuple(f"-{c}" for c in "0123456789.")
