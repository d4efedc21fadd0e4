"""Hydra's basic sweeper without its second composition of every job (``hydra/sweeper=advirl``),
and with launcher errors said in one line.

Hydra finds plugins only in the ``hydra_plugins`` namespace package, hence this module's home.
Hydra's basic sweeper is private (:mod:`advirl.adapters.hydra` has a public stand-in).

The basic sweeper composes every job once, in the main process, to validate the batch, and
the launcher then composes them again (the joblib launcher every job in its workers;
advirl's launcher each signature once). A bad override value still fails that job,
recorded as failed, so this sweeper validates only the first job of each batch, which
catches a misspelt key at once. A launcher's error closes the sweep's parent run FAILED
(:func:`advirl.callbacks.closing_parent_on_error`).
"""

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import DictConfig

from advirl.adapters.hydra import basic_sweeper
from advirl.callbacks import closing_parent_on_error

BasicSweeper, BasicSweeperConf = basic_sweeper()


class FirstJobValidatingSweeper(BasicSweeper):
    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        super().validate_batch_is_legal(batch[:1])

    def setup(self, *, config: DictConfig, **kwargs: Any) -> None:
        with closing_parent_on_error(config):  # the launcher is built here
            super().setup(config=config, **kwargs)

    def sweep(self, arguments: list[str]) -> Any:
        with closing_parent_on_error(self.config):
            return super().sweep(arguments)


@dataclass
class FirstJobValidatingSweeperConf(BasicSweeperConf):
    _target_: str = "hydra_plugins.advirl_sweeper.sweeper.FirstJobValidatingSweeper"


ConfigStore.instance().store(
    group="hydra/sweeper", name="advirl", node=FirstJobValidatingSweeperConf, provider="advirl"
)
