"""A request's time estimate from the rates this machine measured before (crowdjax.rates)."""

import pytest

from crowdjax.cli import StudyProgress
from crowdjax.rates import Rate, RateBook, describe_estimate, estimate, rates_path
from crowdjax.study import Arm


def test_a_rate_book_keeps_the_latest_rate_of_each_machine_and_cost(tmp_path):
    path = tmp_path / "rates" / "rates.json"
    book = RateBook(path, "machine A")
    assert book.get("cv") is None
    book.record("cv", Rate(100.0, 5.0))
    book.record("cv", Rate(120.0, 4.0))
    RateBook(path, "machine B").record("cv", Rate(7.0, 1.0))  # another machine, same file
    assert RateBook(path, "machine A").get("cv") == Rate(120.0, 4.0)
    assert RateBook(path, "machine B").get("cv") == Rate(7.0, 1.0)
    assert RateBook(path, "machine A").get("cvn") is None


@pytest.mark.parametrize("text", ["not json", "[1, 2]", '{"machine A": {"cv": {"x": 1}}}'])
def test_an_unreadable_rate_book_gives_no_rate_and_is_rewritten(tmp_path, text):
    path = tmp_path / "rates.json"
    path.write_text(text)
    book = RateBook(path, "machine A")
    assert book.get("cv") is None
    book.record("cvn", Rate(3.0, 2.0))
    assert RateBook(path, "machine A").get("cvn") == Rate(3.0, 2.0)


def test_the_rates_file_comes_from_the_environment(tmp_path):
    assert rates_path({"CROWDJAX_RATES": str(tmp_path / "r.json")}) == tmp_path / "r.json"
    assert rates_path({}).name == "rates.json"
    for off in ("off", "OFF", "", " "):
        assert rates_path({"CROWDJAX_RATES": off}) is None


def test_the_estimate_adds_up_the_arms_it_has_rates_for_and_names_the_others():
    book = RateBook(None, "machine")
    book.record("a", Rate(100.0, 10.0))
    book.record("b", Rate(50.0, 20.0))
    arms = [Arm("cv", 1000, "a", 2), Arm("cvn", 500, "b", 2), Arm("sgan-20", 500, "c", 2)]
    result = estimate(book, arms)
    assert result.parts == (("cv", 20.0), ("cvn", 30.0))
    assert result.seconds == 50.0 and result.unknown == ("sgan-20",)
    assert describe_estimate(result, 2000).startswith(
        "2,000 trials: at least 50 s to compile and run (cv 20 s"
    )
    assert "no rate yet for sgan-20" in describe_estimate(result, 2000)
    known = estimate(book, arms[:2])
    assert describe_estimate(known, 1500).startswith(
        "1,500 trials: about 50 s to compile and run (cv 20 s, cvn"
    )
    assert "no time estimate yet" in describe_estimate(estimate(book, arms[2:]), 500)
    unkept = describe_estimate(estimate(book, arms[2:]), 500, kept=False)
    assert "no time estimate yet" in unkept and "kept" not in unkept  # CROWDJAX_RATES=off


def test_the_progress_estimates_a_request_from_the_rates_its_last_run_kept(capsys):
    book = RateBook(None, "machine")
    arms = [Arm("cv", 4, "cv cost", 1), Arm("cvn", 4, "cvn cost", 3)]
    first = StudyProgress(book)
    first.plan(arms)
    for label in ("cv", "cvn"):
        for done in (0, 0, 2, 4):  # begins, compiled, two chunks
            first(label, done, 4)
    assert book.get("cv cost") is not None and book.get("cvn cost") is not None
    second = StudyProgress(book)
    second.plan(arms)
    second("cv", 0, 4)
    second("cv", 0, 4)
    second("cv", 4, 4)
    lines = capsys.readouterr().err.splitlines()
    assert "8 trials: no time estimate yet" in lines[0]
    assert [line for line in lines if line.startswith("8 trials: about ")], lines
    cv_end = [line for line in lines if line.startswith("cv: 4 trials in ")]
    assert "; the rest: about " in cv_end[-1]  # cvn's time from the first run's rate
    # each arm's lines name the devices its chunks run on, not all the devices there are
    assert all(" on 1 cpu device, after " in line for line in cv_end)
    assert [line for line in lines if line.startswith("cvn: 4 trials in ")][0].count(
        " on 3 cpu devices, after "
    )


@pytest.mark.slow  # a study and a sweep, smoke-sized
def test_a_request_announces_the_arms_its_progress_then_reports(tmp_path):
    """The arms a study and a sweep plan are those that run: the same labels and totals."""
    from crowdjax.request import Request
    from crowdjax.study import run_study
    from crowdjax.sweep import run_sweep

    class Recording:
        def __init__(self):
            self.planned, self.reported = None, {}

        def plan(self, arms):
            self.planned = [(arm.label, arm.trials) for arm in arms]
            self.devices = {arm.devices for arm in arms}

        def __call__(self, label, done, total):
            self.reported[label] = total

    request = dict(conditions=["aggressive", "distracted"], predictors=["cv"], num_trials=2)
    study = Recording()
    run_study(Request(tmp_path / "study", smoke=True, progress=study, **request))
    assert study.planned == [("cv", 4)] and study.reported == {"cv": 4}
    assert study.devices == {1}  # two trials: one chunk, one device
    sweep = Recording()
    # one setting, so the study's compiled program serves the sweep and its confirmation
    grid = dict(goal=(1.0,), danger=(4.0,), personal_space=(0.1,), consistency=(1.0,))
    swept = Request(tmp_path / "sweep", smoke=True, progress=sweep, seed=1, **request)
    run_sweep(swept, grid=grid, confirm_seed=1)
    assert sweep.planned == [("cv", 4), ("cv (confirm)", 4)]
    assert sweep.reported == dict(sweep.planned)
    # the sweep's choice run as a study: its report says where the weights came from
    chosen = tmp_path / "sweep" / "chosen_weights.json"
    run_study(Request(tmp_path / "chosen", smoke=True, weights_file=chosen, **request))
    report = (tmp_path / "chosen" / "report.md").read_text()
    assert (
        "- `cv`: goal=1 danger=4 personal_space=0.1 consistency=1 (from `chosen_weights.json`)"
        in report
    )
