"""Which verdicts changed since the last committed report (docs/report/report.json), and why.

A verdict is matched to the previous report's by its statement, or through RULE_CHANGES where this
report restated it; the reason given is the rule change when there was one, else the data and models
(the same rule on new numbers).
"""

from __future__ import annotations

import json
from pathlib import Path

SAME_RULE = "same rule, new numbers"
RULE_CHANGES: dict[str, tuple[str, str]] = {
    # new statement: (the previous report's statement, why the rule changed). Only the changes since the committed
    # report: a report lists the ones it applied in its JSON ("rule_changes"), and the next report compares with it
    # by statement. Emptied after the report of issue 19's item 6 (claims 2-5 and 7d's rules) was committed.
}
DROPPED: dict[str, str] = {
    # the previous report's statement: why this report no longer judges it
}


def changed_verdicts(previous: Path | None, claims: list) -> list[str]:
    """Markdown lines: every verdict whose value or rule differs from the previous report's."""
    if previous is None or not Path(previous).is_file():
        return [f"No previous report at {previous}: nothing to compare."]
    try:
        report = json.loads(Path(previous).read_text())
        old = {v["statement"]: v["verdict"] for c in report["claims"] for v in c["verdicts"]}
        applied = set(report.get("rule_changes", []))
    except (ValueError, KeyError, TypeError) as e:
        return [f"The previous report {previous} is unreadable ({e}): nothing to compare."]
    lines, matched = [], set()
    for c in claims:
        for statement, verdict, _ in c.verdicts:
            before, why = RULE_CHANGES.get(statement, (statement, None))
            if statement in applied or (statement in old and before != statement):
                before, why = statement, None  # the previous report judged it by this rule already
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
