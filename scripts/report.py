"""Sweep figures and the claims report from MLflow runs.

python scripts/report.py --experiment thesis_cliffworld --experiment thesis_fourrooms --out docs/report
"""

import argparse
import sys
from pathlib import Path

from advirl.report import build_report
from advirl.tracking import resolve_uri


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--experiment", action="append", required=True, help="MLflow experiment (repeatable)")
    parser.add_argument("--out", type=Path, default=Path("report"), help="output directory (default: report/)")
    parser.add_argument("--tracking-uri", action="append", help="tracking store (repeatable; default: "
                        "sqlite:///mlruns/mlflow.db); each is searched for the experiments it holds")  # fmt: skip
    args = parser.parse_args()
    uris = [resolve_uri(uri, Path.cwd()) for uri in args.tracking_uri or ["sqlite:///mlruns/mlflow.db"]]
    try:
        paths = build_report(args.experiment, uris, args.out)
    except ValueError as err:  # no runs, or runs the report refuses to average together
        sys.exit(f"report: {err}")
    for path in paths:
        print(path)


if __name__ == "__main__":
    main()
