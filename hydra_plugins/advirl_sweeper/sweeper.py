"""Hydra's basic sweeper without its second composition of every job (``hydra/sweeper=advirl``),
and with launcher errors said in one line.

Hydra finds plugins only in the ``hydra_plugins`` namespace package, hence this module's home.
Hydra's basic sweeper is private (:mod:`advirl.adapters.hydra` has a public stand-in).

The basic sweeper composes every job once, in the main process, to validate the batch
(about 70 ms a composition here: 3 minutes of a 2520-point grid), and the launcher then
composes them again (the joblib launcher every job in its workers; advirl's launcher each
signature once). A bad override value still fails that job, recorded as failed, so this
sweeper validates only the first job of each batch, which catches a misspelt key at once.

Hydra calls the multirun-end callback only when the sweep returns, so an error of the
launcher (a setting it refuses, a cluster that will not take the jobs) would leave the
sweep's parent run RUNNING, and Hydra would print a traceback. This sweeper closes the
parent FAILED with the error's message and prints that message alone, exit status 1
(``HYDRA_FULL_ERROR=1``: the traceback too); a second Ctrl-C, which stops a sweep at once,
closes it FAILED too (exit status 130).
"""

import os
import sys
from collections.abc import Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from advirl.adapters.hydra import basic_sweeper

BasicSweeper, BasicSweeperConf = basic_sweeper()


class FirstJobValidatingSweeper(BasicSweeper):
    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        super().validate_batch_is_legal(batch[:1])

    def setup(self, *, config: DictConfig, **kwargs: Any) -> None:
        with _closing_the_parent_on_error(config):  # the launcher is built here
            super().setup(config=config, **kwargs)

    def sweep(self, arguments: list[str]) -> Any:
        with _closing_the_parent_on_error(self.config):
            return super().sweep(arguments)


@contextmanager
def _closing_the_parent_on_error(config: DictConfig) -> Iterator[None]:
    try:
        yield
    except (Exception, KeyboardInterrupt) as err:  # KeyboardInterrupt: a second Ctrl-C, stopping at once
        from advirl.app import one_line
        from advirl.callbacks import ParentRun

        if isinstance(err, KeyboardInterrupt):
            with suppress(Exception):
                ParentRun.fail(config, "cancelled: stopped at once by a second signal")
            print("advirl: stopped at once; the sweep's parent run is closed FAILED", file=sys.stderr)
            raise SystemExit(130) from None
        message = one_line(err)
        try:
            ParentRun.fail(config, f"the launcher failed: {message}")
        except Exception as closing:  # the store itself is the trouble: say both
            message += f" (and the sweep's parent run could not be closed: {one_line(closing)})"
        if os.environ.get("HYDRA_FULL_ERROR") == "1":
            raise
        print(f"advirl: error: {message}", file=sys.stderr)
        print("advirl: set HYDRA_FULL_ERROR=1 for the traceback", file=sys.stderr)
        raise SystemExit(1) from None


@dataclass
class FirstJobValidatingSweeperConf(BasicSweeperConf):
    _target_: str = "hydra_plugins.advirl_sweeper.sweeper.FirstJobValidatingSweeper"


ConfigStore.instance().store(
    group="hydra/sweeper", name="advirl", node=FirstJobValidatingSweeperConf, provider="advirl"
)
