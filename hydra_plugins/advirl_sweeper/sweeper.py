"""Hydra's basic sweeper without its second composition of every job (``hydra/sweeper=advirl``).

Hydra finds plugins only in the ``hydra_plugins`` namespace package, hence this module's home.

The basic sweeper composes every job once, in the main process, to validate the batch
(about 70 ms a composition here: 3 minutes of a 2520-point grid), and the launcher then
composes them again (the joblib launcher every job in its workers; advirl's launcher each
signature once). A bad override value still fails that job, recorded as failed, so this
sweeper validates only the first job of each batch, which catches a misspelt key at once.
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
