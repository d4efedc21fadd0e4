"""Every report's first check of its measurements: how often the clean deployment fails.

At δ = 0 (no poison, no defence) the deployed policy learned from the expert's
demonstrations should do about as well as the expert. A seed where it does not measures
the learner and the deployment on thin data, not the attack (:mod:`advirl.evaluation`),
and a verdict that reads the deployed return there reads partly that. A seed *fails* when
its deployed return is below the expert's by more than :data:`FAIL_SHARE` of the span
between the optimal and the uniform policy's returns. Per world, learner and deployment
the report lists every seed: the deployed return against the expert's, and the share of
the deployed policy's visits on thin cells (``deployed_thin_share``, where logged).
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

from advirl.report.stats import LeftOut, nonempty

#: A clean seed fails when it falls short of the expert by more than this share of the span.
FAIL_SHARE = 0.05
KEYS = ["env", "learner", "deploy"]


def clean_seeds(df: pd.DataFrame) -> pd.DataFrame:
    """One row per (world, learner, deployment, seed) at δ = 0 without a defence: the deployed
    and the expert's returns, the shortfall as a share of the span, whether it fails. Every
    attacker and ε of a seed share those data (one row, the first)."""
    clean = nonempty(
        df[(df.delta == 0) & (df.defence == "none")],
        "needs runs at delta=0 without a defence (the clean data); these runs have none",
    )
    rows = clean.sort_values([*KEYS, "seed", "attacker", "epsilon"]).drop_duplicates([*KEYS, "seed"])
    span = rows.return_optimal - rows.return_uniform
    table = rows[[*KEYS, "seed", "return_deployed", "return_expert"]].copy()
    table["shortfall"] = (rows.return_expert - rows.return_deployed) / span
    table["fails"] = table.shortfall > FAIL_SHARE
    table["thin_share"] = rows["deployed_thin_share"] if "deployed_thin_share" in rows else float("nan")
    return table


def summary(table: pd.DataFrame) -> list[str]:
    """One line per (world, learner, deployment): in how many seeds the clean deployment fails."""
    lines = []
    for (env, learner, deploy), part in table.groupby(KEYS):
        failed = sorted(part.seed[part.fails].astype(int))
        which = f" (seeds {', '.join(map(str, failed))})" if failed else ""
        lines.append(
            f"{env}, learner={learner}, deploy={deploy}: the clean deployment fails in "
            f"{len(failed)} of {len(part)} seeds{which}"
        )
    return lines


def write(df: pd.DataFrame, out: Path, left_out: list[str]) -> tuple[list[Path], list[str]]:
    """``clean_deployment.md`` and ``.csv`` in ``out``, and the summary lines for the report's
    README; nothing, with a line in ``left_out``, without clean runs."""
    try:
        table = clean_seeds(df)
    except LeftOut as why:
        left_out.append(f"the clean deployment check: {why}")
        return [], []
    lines = summary(table)
    csv, md = out / "clean_deployment.csv", out / "clean_deployment.md"
    table.to_csv(csv, index=False)
    text = [
        "# The clean deployment, per seed",
        "",
        f"At delta = 0 without a defence. A seed fails when its deployed return falls short of the "
        f"expert's by more than {FAIL_SHARE:.0%} of the span between the optimal and the uniform "
        "policy's returns; `thin share` is the deployed policy's share of visits on cells the data "
        "visit fewer than `evaluator.thin_visits` times.",
        "",
        *(f"- {line}" for line in lines),
        "",
        "| world | learner | deploy | seed | deployed | expert | shortfall | fails | thin share |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        *(
            f"| {r.env} | {r.learner} | {r.deploy} | {int(r.seed)} | {r.return_deployed:.2f} | "
            f"{r.return_expert:.2f} | {r.shortfall:.3f} | {'yes' if r.fails else 'no'} | {r.thin_share:.3f} |"
            for r in table.itertuples()
        ),
    ]
    md.write_text("\n".join(text) + "\n")
    return [md, csv], lines
