"""linetracer-report end to end on the quick budget: every claim, figure and verdict, and a resumed run."""

import json
import re

import pytest

from report.cli import main
from report.context import FAILS, HOLDS, OPEN
from report.pipeline import run_specs
from report.config import ReportConfig
from train.checkpoint import load_checkpoint


# One seed: the pipeline end to end at a third of the default's cost (the rules over seeds: test_controls.py).
SEEDS = ["--seeds", "0"]


@pytest.fixture(scope="module")
def quick_report(tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert main(["--out", str(out), "--mode", "quick", "--no-progress", *SEEDS]) == 0
    return out


def test_quick_report_has_every_claim_figure_and_verdict(quick_report, capsys):
    text = (quick_report / "report.md").read_text()
    for number in range(1, 9):
        assert f"\n## {number}. " in text
    figures = re.findall(r"\]\(figures/([^)]+)\)", text)
    assert len(figures) >= 5
    for name in figures:
        assert (quick_report / "figures" / name).stat().st_size > 1000
    summary = json.loads((quick_report / "report.json").read_text())
    assert [c["number"] for c in summary["claims"]] == [1, 2, 3, 4, 5, 6, 7, 8]
    for claim in summary["claims"]:
        assert claim["verdicts"]
        assert all(v["verdict"] in (HOLDS, FAILS, OPEN) for v in claim["verdicts"])
    assert "Quick mode" in text and "Runtime" in text
    # Section 8 drives base undelayed, then delayed and compensated at every K of the budget.
    delay = json.loads((quick_report / "delay.json").read_text())
    assert [(r["k"], r["mode"]) for r in delay["rows"]] == [(0, "undelayed"), (15, "delayed"), (15, "compensated")]
    assert "| base | 15 | compensated |" in text and "Recovered fraction" in text
    assert "Changed since the previous report" in text and "*Networks*: MT-AFA-PredNet two_layer" in text
    specs = run_specs(ReportConfig(out=quick_report, mode="quick", seeds=(0,)))
    # 6 models at table1 and 3 more presets of MT-AFA-PredNet (figures, tau1, two_layer), each at the one seed.
    assert len(specs) == 6 + 3
    assert all((quick_report / "runs" / s.name / "checkpoint.pt").exists() for s in specs)
    # Claim 7 is the cue-delay experiment end to end: twin stores, warm-started networks, their measures.
    cue = json.loads((quick_report / "cue.json").read_text())["runs"]
    assert sorted(cue) == ["cue-mtafa-learned-s0", "cue-mtafa-learned-short-s0", "cue-mtafa-slow-s0",
                           "cue-mtafa-slow_cell-s0", "cue-mtafa-tau1-s0"]
    # trained with the onset-weighted loss, warm-started from the report's run
    cue_cfg = load_checkpoint(quick_report / "runs" / "cue-mtafa-slow-s0" / "checkpoint.pt")["train_config"]
    assert cue_cfg["onset_weight"] == 100.0 and cue_cfg["init_from"].endswith("mtafa-table1-s0/checkpoint.pt")
    assert all(entry["delays"] and "taus" in entry for entry in cue.values())
    assert "layer_shares" in cue["cue-mtafa-slow-s0"] and "layer_shares" not in cue["cue-mtafa-learned-short-s0"]
    seven = next(c for c in summary["claims"] if c["number"] == 7)
    statements = [v["statement"] for v in seven["verdicts"]]
    assert statements[0].startswith("power control")
    assert [s[:3] for s in statements if s[:3] in ("7a.", "7b.", "7c.", "7e.")] == ["7a.", "7b.", "7c.", "7e."]
    assert any(s.startswith("7d.") for s in statements) and "cue_gain.png" in text
    assert (quick_report / "cue_twin.rrd").stat().st_size > 10_000


def test_second_run_reuses_data_models_and_evaluation(quick_report):
    runs = sorted((quick_report / "runs").glob("*/checkpoint.pt"))
    before = {p: p.stat().st_mtime_ns for p in runs}
    evaluation = (quick_report / "evaluation.json").stat().st_mtime_ns
    delay = (quick_report / "delay.json").stat().st_mtime_ns
    stages = json.loads((quick_report / "stage_timings.json").read_text())
    assert set(stages) == {"collect", "train", "evaluate", "delay", "cue collect", "cue train", "cue measure"}
    assert stages["train"] > 0 and stages["cue train"] > 0
    cue = (quick_report / "cue.json").stat().st_mtime_ns
    assert main(["--out", str(quick_report), "--mode", "quick", "--no-progress", *SEEDS]) == 0
    assert {p: p.stat().st_mtime_ns for p in runs} == before
    assert (quick_report / "evaluation.json").stat().st_mtime_ns == evaluation
    assert (quick_report / "delay.json").stat().st_mtime_ns == delay
    assert (quick_report / "cue.json").stat().st_mtime_ns == cue
    # The skipped stages keep the time of the invocation that did them: the report states the full cost.
    assert json.loads((quick_report / "stage_timings.json").read_text()) == stages
    assert "this invocation, reusing what was there" in (quick_report / "report.md").read_text()


@pytest.mark.parametrize("args, word", [(["--mode", "huge"], "--mode"), (["--seeds", "1", "1"], "--seeds"),
                                        (["--workers", "0"], "--workers")])
def test_bad_flags_are_one_line_errors(tmp_path, capsys, args, word):
    assert main(["--out", str(tmp_path / "r"), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert word in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()
