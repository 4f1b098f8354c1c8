"""The cue-delay experiment's rules (report/cue.py), each able to fail, on hand-made summaries."""

import pytest

from report.context import FAILS, HOLDS, OPEN
from report.cue import MARGIN, layer_verdict, learned_tau_verdict, power_control, retention, title_verdict
from report.memory import DelaySummary

DELAYS = (10, 25, 50, 100)


def summaries(means: list[float], half: float = 0.005) -> list[DelaySummary]:
    return [DelaySummary(d, 40, 20, m, 0.01, m - half, m + half) for d, m in zip(DELAYS, means)]


def test_retention_is_the_longest_delay_whose_interval_excludes_zero():
    assert retention(summaries([0.2, 0.1, 0.0, 0.05])) == 100
    assert retention(summaries([0.2, 0.003, 0.0, 0.0])) == 10
    assert retention(summaries([0.0, 0.0, 0.0, 0.0])) == 0


def test_the_power_control_needs_one_network_above_zero_at_the_shortest_delay_in_every_seed():
    seen = summaries([0.2, 0.0, 0.0, 0.0])
    blind = summaries([0.0, 0.0, 0.0, 0.0])
    assert power_control({"a": [seen, seen], "b": [blind, blind]})
    assert not power_control({"a": [seen, blind], "b": [blind, seen]})


def test_the_title_claim_holds_only_with_the_margin_at_every_long_delay_in_every_seed():
    tau1 = summaries([0.2, 0.1, 0.01, 0.0])
    slow = summaries([0.2, 0.1, 0.01 + 2 * MARGIN, 2 * MARGIN])
    barely = summaries([0.2, 0.1, 0.01 + MARGIN / 2, MARGIN / 2])
    worse = summaries([0.2, 0.1, 0.0, 0.0])
    assert title_verdict({"slow": [slow, slow], "learned": [worse, worse]}, [tau1, tau1], True)[0] == HOLDS
    assert title_verdict({"slow": [slow, barely], "learned": [worse, worse]}, [tau1, tau1], True)[0] == OPEN
    assert title_verdict({"slow": [worse, worse], "learned": [worse, tau1]}, [tau1, tau1], True)[0] == FAILS
    # Without power nothing can be said, whatever the numbers.
    assert title_verdict({"slow": [slow, slow], "learned": [slow, slow]}, [tau1, tau1], False)[0] == OPEN


def test_the_layer_rule_reads_only_delays_with_a_gain_and_every_seed():
    gain = summaries([0.2, 0.1, 0.0, 0.0])
    top = {10: [0.1, 0.2, 0.6], 25: [0.1, 0.2, 0.7]}
    bottom = {10: [0.6, 0.2, 0.1], 25: [0.7, 0.2, 0.1]}
    assert layer_verdict({"slow": [top, top]}, {"slow": [gain, gain]})[0] == HOLDS
    assert layer_verdict({"slow": [bottom, bottom]}, {"slow": [gain, gain]})[0] == FAILS
    none = summaries([0.0, 0.0, 0.0, 0.0])
    assert layer_verdict({"slow": [top, top]}, {"slow": [gain, none]})[0] == OPEN


def test_learned_tau_must_grow_with_the_longest_delay_in_every_seed():
    assert learned_tau_verdict([[1.2, 3.0, 9.0], [1.1, 2.0, 6.0]], [[1.2, 3.0, 4.0], [1.1, 2.0, 5.0]]) == HOLDS
    assert learned_tau_verdict([[1.2, 3.0, 3.5], [1.1, 2.0, 6.0]], [[1.2, 3.0, 4.0], [1.1, 2.0, 5.0]]) == OPEN
    assert learned_tau_verdict([[1.2, 3.0, 3.0], [1.1, 2.0, 4.0]], [[1.2, 3.0, 4.0], [1.1, 2.0, 5.0]]) == FAILS
    # Taus that stayed where they started (a run too short to move them) are no growth.
    assert learned_tau_verdict([[1.0, 2.0, 2.000001]] * 3, [[1.0, 2.0, 2.0]] * 3) == FAILS


def test_claim_7_judges_the_mtrnn_form_by_the_title_rule_and_against_the_papers_form():
    from dataclasses import asdict

    from report.cue import CUE_RUNS
    from report.cue_stage import cue_verdicts

    def entry(means):
        return {"delays": [asdict(s) for s in summaries(means)], "retention": 0, "taus": [1.0, 1.0, 1.0]}

    gains = {"tau1": [0.2, 0.1, 0.01, 0.0], "slow": [0.2, 0.1, 0.01, 0.0],
             "slow_cell": [0.2, 0.1, 0.01 + 2 * MARGIN, 3 * MARGIN]}
    results = {run.name(seed): entry(gains.get(run.preset, [0.2, 0.1, 0.01, 0.0]))
               for run in CUE_RUNS for seed in (0, 1)}
    verdicts, numbers = cue_verdicts(results, (0, 1))
    by_name = {statement.split(".")[0]: verdict for statement, verdict, _ in verdicts}
    assert by_name["7e"] == HOLDS and by_name["7a"] == FAILS
    assert numbers["mtrnn_form"]["minus_slow"] == pytest.approx([2.5 * MARGIN] * 2)
    results["cue-mtafa-slow_cell-s1"] = entry(gains["slow"])  # one seed without the margin
    assert {s.split(".")[0]: v for s, v, _ in cue_verdicts(results, (0, 1))[0]}["7e"] == OPEN
