"""The sensitivity study: every verdict at the settings the thesis fixes, side by side.

    python scripts/sensitivity.py run [--what thesis headlines] [--headline-seeds-fourrooms 3]
    python scripts/sensitivity.py report [--out docs/sensitivity]

``run`` sweeps, with ``python -m advirl --multirun`` into ``mlruns/`` of the working folder,
one experiment per setting:

* the thesis grids (``+experiment=thesis_<world>``, every seed) at every ``learner.l2`` in
  :data:`L2` × ``n_demos`` in :data:`N_DEMOS`;
* the learner-aware, transfer and black-box presets at ``learner.l2`` ∈ :data:`HEADLINE_L2`.
  The transfer preset's MaxEnt row alone is swept (its other learners have no ``l2``). The
  learner-aware and transfer presets run δ ∈ {0, 0.1, 0.5} alone, the cells their headline
  reads. Four Rooms' presets take 33–53 min at 10 seeds, so they run
  ``--headline-seeds-fourrooms`` seeds (both settings the same seeds).

``report`` reads those runs back (:func:`advirl.report.runs.load_runs`), computes each
setting's verdicts with the studies' own code, and writes ``sensitivity.md`` (claim × setting →
verdict, and whether it survives every setting; :mod:`advirl.report.settings`), one
``claims.md`` per thesis setting with the paired intervals, and the headlines' tables.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from advirl.report import clean, settings
from advirl.report.runs import MixedRunsError, load_runs
from advirl.report.stats import HEADLINE, METRICS, world_stats
from advirl.report.studies import blackbox, learner_aware, thesis

WORLDS = ("cliffworld", "fourrooms")
L2 = (0, 0.01, 0.1)
N_DEMOS = (100, 1000, 10000)
HEADLINE_L2 = (0, 0.01)
PRESETS = ("learner_aware", "transfer", "blackbox")
#: The thesis's own setting, first in every table.
THESIS = "l2=0, n=1000"


def label(l2: float, n_demos: int | None = None) -> str:
    return f"l2={l2:g}" + ("" if n_demos is None else f", n={n_demos}")


def experiment(world: str, l2: float, n_demos: int | None = None, preset: str = "thesis") -> str:
    """The experiment of one setting's runs: ``sens_<world>[_<preset>]_l2_<l2>[_n_<n_demos>]``."""
    study = "" if preset == "thesis" else f"_{preset}"
    return f"sens_{world}{study}_l2_{l2:g}" + ("" if n_demos is None else f"_n_{n_demos}")


def sweeps(headline_seeds: int) -> dict[str, list[list[str]]]:
    """The study's sweeps, as ``python -m advirl --multirun`` arguments, by part."""
    fixed = ["tracking.report=false", "figures=false"]
    thesis_runs = [
        [f"+experiment=thesis_{w}", f"learner.l2={l2}", f"n_demos={n}", f"tracking.experiment={experiment(w, l2, n)}"]
        for w in WORLDS
        for l2 in L2
        for n in N_DEMOS
    ]
    headline_runs = []
    for w in WORLDS:
        seeds = [] if w == "cliffworld" else [f"seed=range({headline_seeds})"]
        for preset in PRESETS:
            # The headline reads δ = 0, 0.1 and 0.5 alone; the black box's medians every δ.
            deltas = [] if preset == "blackbox" else ["delta=0,0.1,0.5"]
            for l2 in HEADLINE_L2:
                # The headline reads the transfer preset's MaxEnt row (its other learners have no l2).
                learner = ["learner=maxent", f"learner.l2={l2}"]
                headline_runs.append(
                    [
                        f"+experiment={preset}_{w}",
                        *(learner if preset == "transfer" else [f"learner.l2={l2}"]),
                        *deltas,
                        *seeds,
                        f"tracking.experiment={experiment(w, l2, preset=preset)}",
                    ]
                )
    return {
        "thesis": [[*r, *fixed] for r in thesis_runs],
        "headlines": [[*r, *fixed] for r in headline_runs],
    }


def run(what: list[str], headline_seeds: int, only: list[str] | None = None) -> None:
    """Run the sweeps of the parts ``what``; with ``only``, just those whose experiment is
    named there, in that order."""
    chosen = [args for part in what for args in sweeps(headline_seeds)[part]]
    if only:
        named = {
            next(a for a in args if a.startswith("tracking.experiment=")).split("=", 1)[1]: args for args in chosen
        }
        unknown = sorted(set(only) - set(named))
        if unknown:
            raise SystemExit(f"--only: no sweep writes experiment {unknown}; the sweeps write {sorted(named)}")
        chosen = [named[name] for name in only]
    for args in chosen:
        start = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "advirl", "--multirun", *args], capture_output=True, text=True)
        print(f"{' '.join(args)}: exit {proc.returncode}, {time.perf_counter() - start:.0f} s", flush=True)
        if proc.returncode:
            print(proc.stderr[-2000:], file=sys.stderr)


def thesis_part(uri: str, out: Path) -> list[str]:
    """The thesis claims at every (l2, n_demos): a summary table, then each setting's numbers."""
    by_setting, clean_lines, numbers, missing = {}, [], {}, []
    for l2 in L2:
        for n in N_DEMOS:
            # Each world's runs apart: one code version within each (the report's rule), not across.
            found = [_runs(uri, experiment(w, l2, n), missing) for w in WORLDS]
            if all(f is None for f in found):
                continue
            df = pd.concat([f for f in found if f is not None], ignore_index=True)
            cells, world = thesis.cell_stats(df), world_stats(df)
            claims = thesis.claims(df, cells, world) + thesis.theorem1_claim(df, world)
            key = label(l2, n)
            by_setting[key] = claims
            folder = out / "thesis" / f"l2_{l2:g}_n_{n}"
            folder.mkdir(parents=True, exist_ok=True)
            thesis.write_claims(claims, world, folder / "claims.md")
            clean_lines += [f"{key}: {line}" for line in clean.summary(clean.clean_seeds(df))]
            for c in claims:
                numbers.setdefault((c.number, c.claim, c.world, c.metric), []).append((key, c.numbers, c.verdict))
    order = sorted(by_setting, key=lambda s: s != THESIS)  # the thesis's setting first, where it ran
    table = settings.verdict_table({s: by_setting[s] for s in order})
    lines = [
        "## The thesis claims",
        "",
        "Verdicts of `+experiment=thesis_<world>` (every seed: 30 CliffWorld, 24 Four Rooms) at each "
        "`learner.l2` × `n_demos`, by the thesis report's own rules ([the thresholds](../report/claims.md)). "
        f"`{THESIS}` is the thesis's setting. Each setting's numbers, with the paired intervals, are in "
        "`thesis/l2_<l2>_n_<n>/claims.md` and below.",
        "",
        *settings.markdown(table, order),
        "",
        "The clean deployment at each setting:",
        "",
        *(f"- {line}" for line in clean_lines),
        "",
        *(
            ["Not run (no FINISHED runs in the store): " + ", ".join(f"`{m}`" for m in missing) + ".", ""]
            if missing
            else []
        ),
        "### Each claim's numbers",
        "",
    ]
    for (number, claim, world, metric), rows in sorted(numbers.items()):
        lines += [
            f"**{number}. {claim}** ({world}, `{metric}`)",
            "",
            "| setting | numbers | verdict |",
            "|---|---|---|",
        ]
        lines += [f"| {key} | {text} | {verdict} |" for key, text, verdict in rows]
        lines.append("")
    return lines


def _headline_text(h: dict) -> str:
    if "malicious" not in h:
        return h["verdict"]
    return f"{settings.short_verdict(h['verdict'])}: {h['malicious']:.2f} vs {h['random']:.2f}, {h['difference']}"


def headline_part(uri: str) -> list[str]:
    """The learner-aware, transfer (MaxEnt row) and black-box headlines at each l2."""
    lines = ["## The headlines of the other studies", ""]
    cells: dict[tuple, dict[str, str]] = {}  # (headline, world, deploy, metric, ε) → setting → verdict
    seeds: dict[tuple[str, str], int] = {}
    missing: list[str] = []

    def add(name: str, world: str, deploy: str, h: dict, key: str) -> None:
        cells.setdefault((name, world, deploy, h["metric"], h["epsilon"]), {})[key] = _headline_text(h)

    for w in WORLDS:
        for l2 in HEADLINE_L2:
            key = label(l2)
            df = _runs(uri, experiment(w, l2, preset="learner_aware"), missing)
            if df is not None:
                seeds[(w, f"{key}, learner-aware")] = df.seed.nunique()
                for attacker, pair in learner_aware.HEADLINES.items():
                    for h in settings.headline_rows(df, "deploy", pair):
                        add(f"learner-aware study: 10% {attacker}", w, h["deploy"], h, key)
            df = _runs(uri, experiment(w, l2, preset="transfer"), missing)
            if df is not None:
                seeds[(w, f"{key}, transfer")] = df.seed.nunique()
                for h in settings.headline_rows(df[df.learner == "maxent"], "deploy", HEADLINE):
                    add("transfer study (maxent): 10% qclp", w, h["deploy"], h, key)
    keys = [label(l2) for l2 in HEADLINE_L2]
    lines += [
        "Each cell: the drops from the clean return (mean over seeds) at 10% poison and at 50% random data, "
        "their paired difference with its 95% interval, and the verdict by the headline's rule (it holds when "
        "the first drop is at least 90% of the second; *trivially* when 50% random data lower the return by "
        "under 1% of the span). Seeds: " + "; ".join(f"{w} {key}: {n}" for (w, key), n in sorted(seeds.items())) + ".",
        "",
        "| headline | world | deploy | metric | ε | " + " | ".join(keys) + " | survives |",
        "|---" * (len(keys) + 6) + "|",
    ]
    for (name, w, deploy, metric, epsilon), by_key in cells.items():
        said = [by_key.get(k, "—") for k in keys]
        survives = settings.survival([v for v in said if v != "—"])
        lines.append(
            f"| {name} | {w} | {deploy} | `{metric}` | {epsilon:g} | " + " | ".join(said) + f" | **{survives}** |"
        )
    lines += [
        "",
        "The black-box adversary: median share of the white-box damage over the (n_observed, δ, ε) cells "
        "(1: as harmful as the white box, 0: no harm).",
        "",
        "| world | metric | setting | seeds | `dynamics` | `reward` | `black` |",
        "|---|---|---|---|---|---|---|",
    ]
    for w in WORLDS:
        for l2 in HEADLINE_L2:
            df = _runs(uri, experiment(w, l2, preset="blackbox"), missing)
            if df is None:
                continue
            shares = blackbox.share_table(df)
            for metric in METRICS:
                part = shares[shares.metric == metric].groupby("knowledge").share.median()
                said = " | ".join(f"{part.get(level, np.nan):.2f}" for level in blackbox.LEVELS[1:])
                lines.append(f"| {w} | `{metric}` | {label(l2)} | {df.seed.nunique()} | {said} |")
    if missing:
        lines += ["", "Not run (no FINISHED runs in the store): " + ", ".join(f"`{m}`" for m in missing) + "."]
    return lines


def _runs(uri: str, name: str, missing: list[str]):
    """The runs of experiment ``name``, or ``None`` with its name in ``missing`` where it holds none."""
    try:
        return load_runs([name], uri)
    except MixedRunsError:  # runs the report refuses are an error, not an absence
        raise
    except ValueError:
        missing.append(name)
        return None


def report(uri: str, out: Path, parts: list[str]) -> None:
    out.mkdir(parents=True, exist_ok=True)
    lines = ["# The sensitivity study", "", f"Built by `python scripts/sensitivity.py report` from {uri}.", ""]
    if "thesis" in parts:
        lines += thesis_part(uri, out)
    if "headlines" in parts:
        lines += headline_part(uri)
    (out / "sensitivity.md").write_text("\n".join(lines) + "\n")
    print(f"wrote {out / 'sensitivity.md'}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("command", choices=["run", "report"])
    parser.add_argument("--what", nargs="+", choices=["thesis", "headlines"], default=["thesis", "headlines"])
    parser.add_argument("--headline-seeds-fourrooms", type=int, default=3)
    parser.add_argument("--only", nargs="+", metavar="EXPERIMENT", help="run: just the sweeps into these experiments")
    parser.add_argument("--tracking-uri", default=f"sqlite:///{Path('mlruns/mlflow.db').resolve()}")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "docs" / "sensitivity")
    args = parser.parse_args()
    if args.command == "run":
        run(args.what, args.headline_seeds_fourrooms, args.only)
    else:
        report(args.tracking_uri, args.out, args.what)


if __name__ == "__main__":
    main()
