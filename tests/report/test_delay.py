"""Section 8's arithmetic: the recovered fraction of a delay's cost, and the verdict over it."""

import math

from report.context import FAILS, HOLDS, OPEN
from report.delay import delay_compensation, recovered_fractions


def _result(rows):
    tracks = sorted({r[0] for r in rows})
    keys = ("track", "k", "mode", "cross_cm", "losses")
    full = [dict(zip(keys, r), laps=1.0, terminated=False, delayed_mse=0.0, policy_mse=0.0) for r in rows]
    return {"setup": {"run": "mtafa-table1-s0", "step": 1, "tracks": tracks, "delays": [0, 15], "laps": 1,
                      "max_steps": 10}, "rows": full}


class _Ctx:
    def __init__(self, delay):
        self.delay = delay


def test_recovered_fraction_is_the_share_of_the_cost_won_back_and_nan_below_the_floor():
    result = _result([("a", 0, "undelayed", 0.5, 0.0), ("a", 15, "delayed", 1.5, 10.0),
                      ("a", 15, "compensated", 1.0, 0.0), ("b", 0, "undelayed", 0.5, 1.0),
                      ("b", 15, "delayed", 0.505, 1.0), ("b", 15, "compensated", 0.5, 2.0)])
    fractions = recovered_fractions(result)[15]
    assert math.isclose(fractions["cross_cm"][0], 0.5) and math.isclose(fractions["losses"][0], 1.0)
    # Track b: the delay costs 0.005 cm (< 0.01) and no losses: nothing to recover, whatever compensation did.
    assert math.isnan(fractions["cross_cm"][1]) and math.isnan(fractions["losses"][1])
    claim = delay_compensation(_Ctx(result))
    assert claim.number == 8 and claim.verdicts[0][1] == HOLDS and math.isclose(claim.numbers["recovered_min"], 0.5)


def test_verdict_fails_when_compensation_wins_back_little_and_is_open_without_a_cost():
    worse = _result([("a", 0, "undelayed", 0.5, 0.0), ("a", 15, "delayed", 1.5, 0.0),
                     ("a", 15, "compensated", 1.4, 0.0)])
    assert delay_compensation(_Ctx(worse)).verdicts[0][1] == FAILS
    free = _result([("a", 0, "undelayed", 0.5, 0.0), ("a", 15, "delayed", 0.5, 0.0),
                    ("a", 15, "compensated", 0.5, 0.0)])
    assert delay_compensation(_Ctx(free)).verdicts[0][1] == OPEN
