"""Progress on stderr: a bar per arm of a study (compiling, then its trials), and one line at
its end with its rate, its compile time and what the rest should take (:mod:`crowdjax.rates`)."""

from __future__ import annotations

import sys
import time

from crowdjax.cli.runtime import cpu_cores, devices_text


def progress_bar(total: int, description: str, unit: str = "win", initial: int = 0):
    from tqdm import tqdm

    return tqdm(
        total=total, desc=description, unit=unit, leave=False, file=sys.stderr, initial=initial
    )


class StudyProgress:
    """A study's ``progress(label, done, total)`` on stderr: while a label's program compiles, a
    bar that says so; then a bar of its trials whose rate and time left count the running alone
    (the study repeats ``done`` when compilation ends); at its end, one line with its rate and
    its compile time, and the time the study's other arms are estimated to take. ``plan(arms)``
    (before any work) prints the whole request's estimate from this machine's earlier rates
    (:mod:`crowdjax.rates`), and every arm that runs keeps its rate there for the next."""

    def __init__(self, book=None):
        from crowdjax import rates

        self.book = book or rates.RateBook(
            rates.rates_path(), rates.machine(cpu_cores(), devices_text())
        )
        self.phases = {}  # label -> [bar, seconds compiling (None: not yet), start, done at start]
        self.arms = {}  # label -> Arm, of the plan

    def _on(self, name: str) -> str:
        """The devices arm ``name`` runs on (all, where it is not in the plan)."""
        arm = self.arms.get(name)
        return devices_text(None if arm is None else arm.devices)

    def _write(self, line: str) -> None:
        from tqdm import tqdm

        tqdm.write(line, sys.stderr)

    def plan(self, arms) -> None:
        from crowdjax import rates

        self.arms = {arm.label: arm for arm in arms}
        estimate = rates.estimate(self.book, arms)
        trials = sum(arm.trials for arm in arms)
        self._write(rates.describe_estimate(estimate, trials, kept=self.book.path is not None))

    def __call__(self, name, done, total):
        now = time.perf_counter()
        if name not in self.phases:
            bar = progress_bar(total, f"{name}: compiling for {self._on(name)}", unit="trial")
            self.phases[name] = [bar, None, now, done]
            return
        bar, compiled, start, first = self.phases[name]
        if compiled is None and done == bar.n:  # compiled: the trials start now
            bar.close()
            bar = progress_bar(total, f"{name} trials on {self._on(name)}", "trial", initial=done)
            self.phases[name] = [bar, now - start, now, done]
            return
        bar.update(done - bar.n)
        if done < total:
            return
        bar.close()
        if compiled is None:
            self._write(f"{name}: {total} trials, read back from earlier chunks")
            return
        seconds = now - start
        self._write(
            f"{name}: {done - first} trials in {seconds:.1f} s ({(done - first) / seconds:.1f} "
            f"trials/s) on {self._on(name)}, after {compiled:.1f} s of compilation"
            + self._finished(name, (done - first) / seconds, compiled)
        )

    def _finished(self, name: str, trials_per_second: float, compiled: float) -> str:
        """Keep arm ``name``'s rate; the rest of the plan's estimate, to end its line."""
        from crowdjax import rates

        if name not in self.arms:
            return ""
        self.book.record(self.arms[name].cost, rates.Rate(trials_per_second, compiled))
        rest = [arm for label, arm in self.arms.items() if label not in self.phases]
        if not rest:
            return ""
        estimate = rates.estimate(self.book, rest)
        if not estimate.parts:
            return ""
        bound = "at least " if estimate.unknown else "about "
        return f"; the rest: {bound}{rates.duration(estimate.seconds)}"
