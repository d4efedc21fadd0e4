"""python -m advirl.report --experiment thesis_cliffworld --experiment thesis_fourrooms --out docs/report

Writes the report of the experiments' FINISHED runs (figures, CSV tables, Markdown claims)
to the output folder, with README.md saying which runs it used and what it left out (a
verdict whose baseline the runs lack), and prints the paths it wrote. Every sweep writes
the report of its own points at its end, to its parent run.
"""

import argparse
import sys
from pathlib import Path

from advirl.report import build_report
from advirl.tracking import resolve_uri


def parser() -> argparse.ArgumentParser:
    """The command's arguments."""
    parser = argparse.ArgumentParser(
        prog="python -m advirl.report", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--experiment", action="append", required=True, help="MLflow experiment (repeatable)")
    parser.add_argument("--out", type=Path, default=Path("report"), help="output directory (default: report/)")
    parser.add_argument(
        "--tracking-uri",
        action="append",
        help="tracking store (repeatable; default: sqlite:///mlruns/mlflow.db); each is searched for the "
        "experiments it holds",
    )
    parser.add_argument(
        "--sweep",
        metavar="RUN_ID",
        help="only the points this sweep ran itself (the child runs of its parent run RUN_ID; the "
        "points it skipped as already FINISHED are earlier sweeps' children, which its end-of-sweep report "
        "includes); default: every FINISHED run of the experiments",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    uris = [resolve_uri(uri, Path.cwd()) for uri in args.tracking_uri or ["sqlite:///mlruns/mlflow.db"]]
    try:
        if args.sweep is None:
            report = build_report(args.experiment, uris, args.out)
        else:
            report = build_report(args.experiment, uris, args.out, parent=args.sweep)
    except ValueError as err:  # no runs, or runs the report refuses to average together
        print(f"report: {err}", file=sys.stderr)
        return 1
    for path in report.paths:
        print(path)
    print(f"report ({report.study} study) of {report.runs}", file=sys.stderr)
    for line in report.left_out:
        print(f"report: left out {line}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
