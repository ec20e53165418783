"""Profiles are complete, differ where the authors' code differs, and docs/profiles.md's table is
the generated one."""

import dataclasses
from pathlib import Path

import pytest

from crowdjax.profiles import PROFILES, differences, differences_markdown, get_profile

README = Path(__file__).resolve().parents[1] / "docs" / "profiles.md"


def test_readme_table_is_the_generated_one():
    text = README.read_text()
    begin, end = "<!-- profiles:begin -->\n", "<!-- profiles:end -->"
    table = text[text.index(begin) + len(begin) : text.index(end)]
    # The package's own profiles (a plugin test of the same session may have added its own).
    own = [get_profile(n) for n in PROFILES.names() if PROFILES.origin(n) == "crowdjax.profiles"]
    assert table == differences_markdown(own), "run python -m crowdjax.profiles and paste"


def test_released_differs_where_the_released_code_does():
    rows = {row["setting"]: row for row in differences([get_profile(n) for n in PROFILES])}
    assert rows["world.end_on_collision"]["released"] == "True"
    assert rows["steps_per_prediction"]["released"] == "1"
    assert "num_headings=20" in rows["predictors.sgan-20.controller"]["released"]
    assert "use_deviation=True" in rows["predictors.sgan-20.controller"]["released"]
    assert "use_deviation=False" in rows["predictors.cv.controller"]["released"]
    assert "noise=ones" in rows["predictors.sgan-1.options"]["released"]
    # What both share is not listed.
    assert "world.dt" not in rows and "history_length" not in rows


def test_a_changed_value_shows_up_and_equal_profiles_have_no_rows():
    base = get_profile("crowdjax")
    assert differences([base, base]) == []
    slower = dataclasses.replace(base, name="slow", steps_per_prediction=2)
    assert [row["setting"] for row in differences([base, slower])] == ["steps_per_prediction"]


def test_trial_configs_follow_the_profile():
    released = get_profile("released")
    config = released.trial_config("sgan-20")
    assert config.steps_per_prediction == 1 and config.record_every == 4
    assert config.mpc_horizon == 3  # 1.2 s on the 0.4 s grid
    assert config.world.end_on_collision
    assert get_profile("crowdjax").trial_config("cv").mpc_horizon == 3  # 1.0 s, rounded up
    assert released.score_window() == pytest.approx(6.8)


def test_unknown_names_are_clear_errors():
    with pytest.raises(ValueError, match="unknown profile 'paper'"):
        get_profile("paper")
    with pytest.raises(ValueError, match="unknown predictor 'lstm' in profile 'released'"):
        get_profile("released").wiring("lstm")  # not registered: no default wiring applies


def test_missing_authors_checkpoint_says_what_and_where(tmp_path):
    import crowdjax.profiles as profiles

    with pytest.raises(FileNotFoundError, match="sgan.pt .*sha256 453fe890d3c2.*Pred2Nav"):
        profiles.released_checkpoint({})
    with pytest.raises(FileNotFoundError, match="CROWDJAX_RELEASED_CHECKPOINT=.*not a file"):
        profiles.released_checkpoint({"CROWDJAX_RELEASED_CHECKPOINT": str(tmp_path / "no.pt")})
    given = tmp_path / "sgan.pt"
    given.write_bytes(b"")
    assert profiles.released_checkpoint({"CROWDJAX_RELEASED_CHECKPOINT": str(given)}) == str(given)
