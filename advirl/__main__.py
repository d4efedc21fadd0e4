import logging
import multiprocessing
import os
import sys

from advirl.adapters.hydra import check_before_instantiating, hide_groups, memoise_help
from advirl.tracking import quiet_mlflow

hide_groups("schema")  # advirl.config.SCHEMA_GROUP, unimported here: the schemas are no members
memoise_help(sys.argv[1:])
quiet_mlflow()

from advirl.app import main, refuse_config_code  # noqa: E402

check_before_instantiating(refuse_config_code)


def nothing_left_running() -> bool:
    """No worker process is left (another launcher's, such as Hydra's joblib) and no Ray
    driver is connected (a local Ray instance is stopped at exit)."""
    ray = sys.modules.get("ray")
    return not multiprocessing.active_children() and (ray is None or not ray.is_initialized())


main()  # Hydra exits non-zero itself when a single run or a sweep's set-up fails
# A sweep's exit status says how its points ended (advirl.sweep.exit_status).
status = sys.modules["advirl.callbacks"].exit_status if "advirl.callbacks" in sys.modules else 0
# A sweep's parent holds MLflow, SQLAlchemy, pandas and matplotlib: tearing those modules
# down takes a noticeable part of a second and frees nothing the system does not free at exit. Every run is
# written by now, so where nothing else needs the interpreter's exit, flush what is
# buffered and leave at once.
if nothing_left_running():
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(status)
sys.exit(status)
