"""How much each verdict depends on the settings a study holds fixed: its verdicts at
several settings, side by side.

A *setting* is a choice held fixed within one report, such as ``learner.l2`` or
``n_demos``: the reports refuse runs that mix settings (:func:`advirl.report.runs.load_runs`),
so each setting's runs are reported apart and this module sets their verdicts side by side.
A verdict *survives* when it reads the same at every setting measured, and *depends* on the
settings otherwise. Verdicts compare by their word ("holds", "partly", "does not hold",
"exceeded", "not measured"); a qualifier such as "(trivially: …)" is kept in the table but
does not make two verdicts differ.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import pandas as pd

from advirl.report.stats import Claim, headline, per_group

#: The words a verdict is compared by (none is the start of another).
VERDICTS = ("does not hold", "not measured", "exceeded", "partly", "holds")


def verdict_word(verdict: str) -> str:
    """The verdict without its qualifier: ``"holds (trivially: …)"`` → ``"holds"``."""
    return next((word for word in VERDICTS if verdict.startswith(word)), verdict)


def short_verdict(verdict: str) -> str:
    """The verdict's word, and ``trivially`` where its qualifier says so: ``"holds (trivially: …)"``
    and ``"holds trivially (…)"`` → ``"holds trivially"``."""
    word = verdict_word(verdict)
    return f"{word} trivially" if "trivially" in verdict else word


def verdict_table(by_setting: Mapping[str, Sequence[Claim]]) -> pd.DataFrame:
    """One row per claim (number, claim, world, metric), one column per setting holding its
    verdict, ``survives``: the verdict's word where every measured setting agrees on it,
    ``depends`` where they differ, and ``measured``: at how many settings it was measured
    (a setting that did not measure a claim is not counted in ``survives``)."""
    rows: dict[tuple, dict[str, str]] = {}
    for setting, claims in by_setting.items():
        for c in claims:
            rows.setdefault((c.number, c.claim, c.world, c.metric), {})[setting] = c.verdict
    index = pd.MultiIndex.from_tuples(sorted(rows), names=["number", "claim", "world", "metric"])
    table = pd.DataFrame([rows[key] for key in index], index=index, columns=list(by_setting))
    table["survives"] = [survival(list(row.dropna())) for _, row in table.iterrows()]
    measured = table[list(by_setting)].apply(
        lambda row: sum(verdict_word(v) != "not measured" for v in row.dropna()), axis=1
    )
    table["measured"] = measured.astype(int)
    return table


def survival(verdicts: Sequence[str]) -> str:
    """The common word of ``verdicts`` if they share one, else ``depends``; ``not measured``
    verdicts are left out, and with nothing measured it is ``not measured``."""
    words = {verdict_word(v) for v in verdicts} - {"not measured"}
    if not words:
        return "not measured"
    return words.pop() if len(words) == 1 else "depends"


def headline_rows(df: pd.DataFrame, group: str, cells: tuple) -> list[dict]:
    """The headline (:func:`advirl.report.stats.headline`) of ``cells`` per (world, value of
    ``group``, metric, ε): the two drops, their paired difference and the verdict; one row
    ``not measured`` (ε NaN) for a group that lacks one of the two attackers."""
    rows = []
    attackers = {attacker for attacker, _ in cells}
    for env, key, span, metric, seeds in per_group(df, group):
        if not attackers <= set(seeds):
            rows.append({"env": env, group: key, "metric": metric, "epsilon": float("nan"), "verdict": "not measured"})
            continue
        poisoned = seeds[seeds.index.get_level_values("delta") > 0]
        for epsilon in sorted(poisoned.index.get_level_values("epsilon").unique()):
            h = headline(seeds, epsilon, span, "", cells)
            rows.append({"env": env, group: key, "metric": metric, "epsilon": epsilon, **h})
    return rows


def markdown(table: pd.DataFrame, settings: Sequence[str]) -> list[str]:
    """``table`` (:func:`verdict_table`) as Markdown lines: a row per claim, a column per setting."""
    lines = [
        "| # | claim | world | metric | " + " | ".join(settings) + " | survives |",
        "|---" * (len(settings) + 5) + "|",
    ]
    for (number, claim, world, metric), row in table.iterrows():
        verdicts = [short_verdict(row[s]) if isinstance(row[s], str) else "—" for s in settings]
        where = "" if row.measured == len(settings) else f" (measured at {row.measured} of {len(settings)})"
        lines.append(
            f"| {number} | {claim} | {world} | `{metric}` | " + " | ".join(verdicts) + f" | **{row.survives}**{where} |"
        )
    return lines
