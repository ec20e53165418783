"""Comparing a run with a stored run of the same command, across machines.

XLA compiles for the CPU it runs on (AVX-512 on an Intel Xeon, AVX2 on an AMD EPYC), so the
float32 results of the same program differ in their last digits between machines: the same
smoke run's ``trials.csv`` differed by 1.8e-6 relative (0.6302834 against 0.63028455, Safety
after an 88-step closed loop) between the project's Xeon and EPYC machines. A stored result is
therefore compared the way its meaning allows:

* what is discrete (condition, predictor, weights label, trial, success, collision, timeout,
  finite: every non-float column) and where a float is undefined (NaN) exactly;
* every float column within ``RTOL`` relative and ``ATOL`` absolute (``|a - b| <= ATOL + RTOL
  |b|``, the two added): 1e-4 relative is about 50 times the cross-machine rounding measured,
  and far below what a real change of the study moves (a changed seed or weight moves Safety,
  path length and the errors by 1e-2 or more; ``tests/test_study.py`` shows both fail).

Within one machine, results are compared byte for byte (the devices, distributed and resume
tests): only this cross-machine comparison needs a tolerance.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

RTOL = 1e-4  # relative: ~50x the measured cross-machine rounding (1.8e-6)
ATOL = 1e-5  # metres, seconds, m/s: for values near zero (a relative bound means nothing there)


def differences(result: pd.DataFrame, stored: pd.DataFrame) -> list[str]:
    """What differs between ``result`` and ``stored`` beyond cross-machine rounding (module
    docstring), one line per column; empty when they agree. Columns ``result`` adds to the
    stored ones are not compared (a new metric does not change the old ones)."""
    missing = [c for c in stored.columns if c not in result.columns]
    if missing:
        return [f"columns missing: {', '.join(missing)}"]
    if len(result) != len(stored):
        return [f"{len(result)} rows, stored {len(stored)}"]
    found = []
    for column in stored.columns:
        ours, theirs = result[column].reset_index(drop=True), stored[column]
        if pd.api.types.is_float_dtype(theirs) or pd.api.types.is_float_dtype(ours):
            a = ours.to_numpy(dtype=float)
            b = theirs.to_numpy(dtype=float)
            undefined = np.isnan(a) != np.isnan(b)
            both = ~np.isnan(a) & ~np.isnan(b)
            far = np.zeros_like(both)
            far[both] = np.abs(a[both] - b[both]) > ATOL + RTOL * np.abs(b[both])
            bad = np.flatnonzero(undefined | far)
            if bad.size:
                row = bad[0]
                found.append(
                    f"{column}: {bad.size} rows differ, first row {row}: {a[row]!r} against "
                    f"stored {b[row]!r}"
                )
        else:
            bad = np.flatnonzero(ours.astype(str).to_numpy() != theirs.astype(str).to_numpy())
            if bad.size:
                row = bad[0]
                found.append(
                    f"{column}: {bad.size} rows differ, first row {row}: {ours[row]!r} against "
                    f"stored {theirs[row]!r}"
                )
    return found


def assert_matches_stored(result: pd.DataFrame, stored: pd.DataFrame) -> None:
    found = differences(result, stored)
    assert not found, "the run differs from the stored one:\n" + "\n".join(found)
