"""Which verdicts changed since the last committed report (docs/report/report.json), and why.

A verdict is matched to the previous report's by its statement, or through RULE_CHANGES where this
report restated it; the reason given is the rule change when there was one, else the data and models
(the same rule on new numbers).
"""

from __future__ import annotations

import json
from pathlib import Path

SAME_RULE = "same rule; new models (live upper layers) and data (2000-step drives, 20 per track)"
RULE_CHANGES = {
    # new statement: (the previous report's statement, why the rule changed)
    "... and than PredNet (N = 1, no action)": ("... and than PredNet (no action)", "renamed only"),
    "the top layer changes least (Figure 7's reading), and more so than with tau = 1": (
        "the top layer changes least (Figure 7's reading)",
        "the tau = 1 control passed the old rule too and a dead layer won it: now the top layer must also be "
        "steadier, relative to layer 1, than with tau = 1, and alive"),
    "the top layer is slower with a larger tau (figures 2.0 < table1 1.3 < tau1 1.0)": (
        "the top layer is slower with a larger tau (figures 2.0 < table1 1.3 < tau1 1.0)",
        "one seed per preset, and a rule that left a reversed order inconclusive: now 3 seeds per preset and "
        "seed comparisons that fail when the order reverses"),
    "two_layer: ... and most on the first layer": (
        "the variants' representations differ most on the first layer",
        "one unmatched episode per variant (one place inside the region), no baseline: now matched places, "
        "several drives per track, a within-variant baseline and a permutation test, on section 4.2's 2-layer "
        "network"),
    "the units' attention separates left from right turns beyond an untrained network and a shuffled-turn reference": (
        "a layer's dominant unit differs between left and right turns (weight gap >= 0.1)",
        "any softmax of a linear function of the action gives gaps: now against an untrained network and a "
        "shuffled-turn reference"),
    "MT-AFA-PredNet < PredNet without action (N = 1) on junction frames": (
        "MT-AFA-PredNet < PredNet without action on junction frames", "renamed only"),
    "MT-AFA-PredNet < itself with shuffled actions on junction frames": (
        "MT-AFA-PredNet < itself with the action frozen on junction frames",
        "a frozen mean action is an input the model never saw (distribution shift): now its own commands at "
        "other moments"),
}


def changed_verdicts(previous: Path | None, claims: list) -> list[str]:
    """Markdown lines: every verdict whose value or rule differs from the previous report's."""
    if previous is None or not Path(previous).is_file():
        return [f"No previous report at {previous}: nothing to compare."]
    try:
        old = {v["statement"]: v["verdict"] for c in json.loads(Path(previous).read_text())["claims"]
               for v in c["verdicts"]}
    except (ValueError, KeyError, TypeError) as e:
        return [f"The previous report {previous} is unreadable ({e}): nothing to compare."]
    lines, matched = [], set()
    for c in claims:
        for statement, verdict, _ in c.verdicts:
            before, why = RULE_CHANGES.get(statement, (statement, None))
            if before not in old:
                lines.append(f"- {c.number}. {statement}: **{verdict}** (new)")
                continue
            matched.add(before)
            if old[before] != verdict or (why and why != "renamed only"):
                lines.append(f"- {c.number}. {statement}: {old[before]} -> **{verdict}** ({why or SAME_RULE})")
    for statement in old:
        if statement not in matched:
            lines.append(f"- (dropped) {statement}: was {old[statement]}")
    return lines or ["No verdict changed."]
