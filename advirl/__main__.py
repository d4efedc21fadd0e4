import logging
import multiprocessing
import os
import sys

from advirl.help_speedup import apply_if_asked
from advirl.tracking import quiet_mlflow

apply_if_asked(sys.argv[1:])
quiet_mlflow()

from advirl.app import main  # noqa: E402

main()  # Hydra exits non-zero itself when a run fails
# A sweep's parent holds MLflow, SQLAlchemy, pandas and matplotlib: tearing those modules
# down takes ~0.6 s and frees nothing the system does not free at exit. Every run is
# written by now, so flush what is buffered and leave at once, unless worker processes
# are left (another launcher's, such as Hydra's joblib): those shut down at exit as usual.
if not multiprocessing.active_children():
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(0)
