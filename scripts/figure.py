"""Draw a run's full annotated figure from its logged arrays, and log it back to the run.

    python scripts/figure.py RUN_ID [RUN_ID ...] [--tracking-uri sqlite:///mlruns/mlflow.db]

A sweep logs each run's arrays (``figures/point.npz``) and a compact picture; this adds
``figures/point.png``, the figure a single run logs (see :func:`advirl.plots.point_figure`).
"""

import argparse
import tempfile
from pathlib import Path

import matplotlib.pyplot as plt
from mlflow.tracking import MlflowClient

from advirl.plots import point_figure
from advirl.snapshot import PointArrays
from advirl.tracking import resolve_uri


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run_ids", nargs="+", metavar="RUN_ID")
    parser.add_argument("--tracking-uri", default="sqlite:///mlruns/mlflow.db")
    args = parser.parse_args()
    client = MlflowClient(resolve_uri(args.tracking_uri, Path.cwd()))
    for run_id in args.run_ids:
        with tempfile.TemporaryDirectory() as tmp:
            path = client.download_artifacts(run_id, "figures/point.npz", tmp)
            fig = point_figure(PointArrays.load(path))
        client.log_figure(run_id, fig, "figures/point.png")
        plt.close(fig)
        print(f"{run_id}: logged figures/point.png")


if __name__ == "__main__":
    main()
