"""Hydra's basic sweeper without its second composition of every job (``hydra/sweeper=advirl``).

Hydra finds plugins only in the ``hydra_plugins`` namespace package, hence this module's home.

The basic sweeper composes every job once to validate the batch, and the joblib
launcher then composes every job again, in the main process, before it dispatches any
(about 65 ms a composition here: 5.5 minutes of a 2520-point grid). The launcher's own
composition already fails the sweep before any job runs, so this sweeper validates only
the first job of each batch, which still catches a misspelt key at once.
"""

from collections.abc import Sequence
from dataclasses import dataclass

from hydra._internal.core_plugins.basic_sweeper import BasicSweeper, BasicSweeperConf
from hydra.core.config_store import ConfigStore


class FirstJobValidatingSweeper(BasicSweeper):
    def validate_batch_is_legal(self, batch: Sequence[Sequence[str]]) -> None:
        super().validate_batch_is_legal(batch[:1])


@dataclass
class FirstJobValidatingSweeperConf(BasicSweeperConf):
    _target_: str = "hydra_plugins.advirl_sweeper.sweeper.FirstJobValidatingSweeper"


ConfigStore.instance().store(
    group="hydra/sweeper", name="advirl", node=FirstJobValidatingSweeperConf, provider="advirl"
)
