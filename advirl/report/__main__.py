"""python -m advirl.report --experiment thesis_cliffworld --experiment thesis_fourrooms --out docs/report

Writes the report of the experiments' FINISHED runs (figures, CSV tables, Markdown claims)
to the output folder, and prints the paths it wrote.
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
    return parser


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    uris = [resolve_uri(uri, Path.cwd()) for uri in args.tracking_uri or ["sqlite:///mlruns/mlflow.db"]]
    try:
        paths = build_report(args.experiment, uris, args.out)
    except ValueError as err:  # no runs, or runs the report refuses to average together
        print(f"report: {err}", file=sys.stderr)
        return 1
    for path in paths:
        print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
