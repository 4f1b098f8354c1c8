"""Which verdicts changed since the last committed report (docs/report/report.json), and why.

A verdict is matched to the previous report's by its statement, or through RULE_CHANGES where this
report restated it; the reason given is the rule change when there was one, else the data and models
(the same rule on new numbers).
"""

from __future__ import annotations

import json
from pathlib import Path

SAME_RULE = "same rule, new numbers"
_DEAD = ("; a layer is now also dead below an absolute temporal std (report/layers.py ALIVE_STD_MIN, layer 1 "
         "too), and a claim with a dead layer is inconclusive")
_VARIANT_PROBE = (
    "the one-frame control missed the steering transient the recent input still carries, chance was judged on "
    "binomial errors and retention was the first delay below it (noise pulled it to 0): now a control of the "
    "last 25 frames and commands, 95% t-intervals over the held-out drives, retention the largest delay whose "
    "interval excludes chance and the control, inconclusive when neither layer beats the control" + _DEAD)
_CONTROLLED = ("a positive control added: the same test inside the region, where the variants' lines differ; no "
               "\"does not hold\" unless it passed in every seed" + _DEAD)
RULE_CHANGES = {
    # new statement: (the previous report's statement, why the rule changed)
    "the change falls from layer to layer (Table 1 taus)": (
        "the change falls from layer to layer (Table 1 taus)", _DEAD[2:]),
    "the top layer changes least (Figure 7's reading), and more so than with tau = 1": (
        "the top layer changes least (Figure 7's reading), and more so than with tau = 1", _DEAD[2:]),
    "the top layer is slower with a larger tau (figures 2.0 < table1 1.3 < tau1 1.0)": (
        "the top layer is slower with a larger tau (figures 2.0 < table1 1.3 < tau1 1.0)", _DEAD[2:]),
    **{statement: (statement, _CONTROLLED) for preset in ("two_layer", "table1") for statement in (
        f"{preset}: at matched places after the region the variants' states differ more than drives of one "
        "variant do", f"{preset}: ... and most on the first layer")},
    "the top-layer state tells the track far above chance (counted per held-out episode)": (
        "the top-layer state tells the track far above chance",
        "about 3,800 correlated steps per seed were counted as independent samples: now each held-out episode is "
        "one (the track of its mean probability), above chance by 3 binomial standard errors of the episodes"
        + _DEAD),
    "... and better than the bottom layer and the raw frame (per held-out episode)": (
        "... and better than the bottom layer and the raw frame", "counted per held-out episode too" + _DEAD),
    "the units' attention separates left from right turns beyond an untrained network and a shuffled-turn reference": (
        "the units' attention separates left from right turns beyond an untrained network and a shuffled-turn "
        "reference", _DEAD[2:]),
    "... and the units of that layer generate images 2x as different as the untrained network's": (
        "... and the units of that layer generate different images (>= 0.1 of their size)",
        "the untrained network passed the fixed 0.1 itself (0.49-0.71): now the trained difference against the "
        "untrained network's of the same seed, by a factor of 2" + _DEAD),
    **{f"{preset}: the top layer keeps which track was just driven longer than layer 1, beyond the last 25 frames "
       "and commands (variant probe)": (
           f"{preset}: the top layer keeps which track was just driven longer than layer 1 and than the frame "
           "(variant probe)", _VARIANT_PROBE) for preset in ("table1", "two_layer")},
}
DROPPED = {
    # the previous report's statement: why this report no longer judges it
    **{f"{preset}: the top layer keeps which branch was taken longer than layer 1 and than the frame (junction "
       "probe)": "8 merges per held-out set: its threshold (0.97-1.06) could not be passed" for preset in
       ("table1", "two_layer")},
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
            why = f" ({DROPPED[statement]})" if statement in DROPPED else ""
            lines.append(f"- (dropped) {statement}: was {old[statement]}{why}")
    return lines or ["No verdict changed."]
