"""benchmarks/bounds.py: each arm's unavoidable parts, timed, against its goal's budget."""

import json
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

import bounds  # noqa: E402


@pytest.mark.slow  # compiles two S-GAN predictions and three plans
def test_every_arm_has_its_parts_and_their_share_of_the_budget(tmp_path):
    out = tmp_path / "bounds.json"
    bounds.main(["--trials", "2", "--out", str(out)])
    arms = {arm["arm"]: arm for arm in json.loads(out.read_text())["arms"]}
    assert set(arms) == {"sgan-20", "cvn", "sgan-1"}
    assert set(arms["sgan-20"]["us_per_trial_step"]) == {"prediction", "plan"}
    assert set(arms["cvn"]["us_per_trial_step"]) == {"plan"}
    assert set(arms["sgan-1"]["of_which"]) == {"decoder"} and arms["cvn"]["of_which"] == {}
    for arm in arms.values():
        used = sum(arm["us_per_trial_step"].values())
        assert used > 0 and arm["budget_us_per_trial_step"] > 0
        assert arm["parts_of_budget"] == pytest.approx(
            used / arm["budget_us_per_trial_step"], rel=0.02, abs=0.01
        )
