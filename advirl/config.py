"""Structured-config schemas: a misspelt key or a wrong type fails when Hydra composes.

Each config group mirrors a package: ``env`` → :mod:`advirl.envs`, ``attacker`` →
:mod:`advirl.attackers`, ``defence`` → :mod:`advirl.defences`, ``learner`` →
:mod:`advirl.learners`, ``evaluator`` → :mod:`advirl.evaluation`. Group members name their
code with ``_target_``; the app only instantiates classes and functions defined in
``advirl`` or a package listed in ``trusted_packages`` (:mod:`advirl.targets`), unless
``trusted_targets=true``.

A new stage (as the ``defence`` group was) is one schema here, one YAML file per member
under ``conf/``, and one module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Optional

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from advirl.detection.settings import VAEConfig


@dataclass
class CliffWorldConf:
    _target_: str = "advirl.envs.cliffworld"
    width: int = 7
    height: int = 4
    horizon: int = 10
    fail_p: float = 0.3
    reward_default: float = -1.0
    reward_cliff: float = -10.0
    reward_goal: float = 10.0
    discount: float = 1.0


@dataclass
class GridWorldConf:
    _target_: str = "advirl.envs.gridworld"
    layout: str = MISSING  # a packaged layout name, a map file, or inline text
    horizon: int = 50
    slip: float = 0.0
    # By cell name, so that each can be set from the shell: env.rewards.floor=-0.5.
    rewards: dict[str, float] = field(
        default_factory=lambda: {"floor": -1.0, "start": -1.0, "goal": 1.0, "hazard": -3.0, "cliff": -10.0}
    )
    absorbing: list[str] = field(default_factory=lambda: ["G"])
    discount: float = 1.0
    name: Optional[str] = None  # None: the layout's name, or the map file's stem


@dataclass
class OpenGridConf:
    _target_: str = "advirl.envs.open_grid"
    size: int = 16
    horizon: Optional[int] = None  # None: 3 * size
    slip: float = 0.0
    discount: float = 1.0


@dataclass
class OccupancyConf:
    norm: str = "2"
    solver: str = "CLARABEL"
    solver_options: dict[str, Any] = field(default_factory=dict)
    method: str = "auto"


@dataclass
class QCLPConf(OccupancyConf):
    _target_: str = "advirl.attackers.QCLPAttacker"
    entropy: float = 0.0
    # What the adversary knows (advirl.attackers.knowledge): white, dynamics, reward or black.
    knowledge: str = "white"
    n_observed: Optional[int] = None  # expert demonstrations it observes; None: n_demos
    observed: str = "same"  # same: the victim's own; fresh: an independent sample
    prior: float = 1.0  # Dirichlet concentration on each successor of a row's support
    prior_support: str = "local"  # local: the cell and its grid neighbours; all: every state
    margin: float = 0.0  # plan with the radius (1 - margin) * epsilon


@dataclass
class SplitConf(QCLPConf):
    _target_: str = "advirl.attackers.SplitAttacker"
    harm_share: float = 0.5


@dataclass
class LearnerAwareConf(OccupancyConf):
    _target_: str = "advirl.attackers.LearnerAwareAttacker"
    temperatures: list[float] = field(default_factory=lambda: [0.5, 0.2, 0.1, 0.05, 0.02])
    steps: int = 4
    line_search: int = 5
    starts: int = 6
    gap_tol: float = 1e-6


@dataclass
class RandomConf(OccupancyConf):
    _target_: str = "advirl.attackers.RandomAttacker"
    mode: str = "max_entropy"


@dataclass
class NoAttackConf:
    _target_: str = "advirl.attackers.NoAttacker"
    norm: str = "2"


@dataclass
class NoDefenceConf:
    _target_: str = "advirl.defences.NoDefence"


@dataclass
class TrimmedMeanConf:
    _target_: str = "advirl.defences.TrimmedMean"
    beta: float = 0.2


@dataclass
class MedianOfMeansConf:
    _target_: str = "advirl.defences.MedianOfMeans"
    blocks: int = 10


@dataclass
class GeometricMedianConf:
    _target_: str = "advirl.defences.GeometricMedian"
    tol: float = 1e-8
    max_iter: int = 1000


@dataclass
class SpectralFilterConf:
    _target_: str = "advirl.defences.SpectralFilter"
    threshold: float = 2.0
    step: float = 0.01
    max_removed: float = 0.5


@dataclass
class LikelihoodFilterConf:
    _target_: str = "advirl.defences.LikelihoodFilter"
    fraction: float = 0.2
    rounds: int = 1


@dataclass
class PartitionConf:
    _target_: str = "advirl.defences.Partition"
    groups: int = 25


@dataclass
class MaxEntConf:
    _target_: str = "advirl.learners.MaxEntIRL"
    optimizer: str = "lbfgs"
    step: str = "adam"
    lr: float = 0.01
    l2: float = 0.0
    tol: float = 1e-3
    max_iter: int = 1000
    weight_bound: float = 50.0
    lbfgs_memory: int = 80
    precondition: bool = True


@dataclass
class RobustMaxEntConf(MaxEntConf):
    _target_: str = "advirl.learners.RobustMaxEntIRL"
    radius: float = 1.0
    norm: str = "2"


@dataclass
class BayesianConf:
    _target_: str = "advirl.learners.BayesianIRL"
    beta: float = 1.0
    likelihood: str = "optimal"
    prior: str = "gaussian"
    prior_scale: float = 1.0
    sampler: str = "hmc"
    chains: int = 2
    samples: int = 300
    warmup: int = 300
    leapfrog_steps: int = 8
    thin: int = 1
    seed: int = 0


@dataclass
class ProjectionConf:
    _target_: str = "advirl.learners.ProjectionIRL"
    tol: float = 0.1
    max_iter: int = 500


@dataclass
class EvaluatorConf:
    _target_: str = "advirl.evaluation.Evaluator"
    deploy: str = "greedy"
    n_eval: int = 1000
    thin_visits: int = 5
    pessimistic: bool = False


@dataclass
class DetectConf:
    detectors: list[str] = field(
        default_factory=lambda: [
            "likelihood_expert",
            "likelihood_relearned",
            "mahalanobis",
            "vae_latent",
            "vae_reconstruction",
        ]
    )
    vae: VAEConfig = field(default_factory=VAEConfig)


@dataclass
class ExpertConf:
    alpha: float = 1.0


@dataclass
class CacheConf:
    enabled: bool = True
    dir: str = "${output_dir}/cache"


class ReportRuns(StrEnum):
    """The runs a sweep's end-of-sweep report is built from."""

    sweep = "sweep"  # the sweep's own points
    experiment = "experiment"  # every FINISHED run in its experiment


@dataclass
class TrackingConf:
    uri: str = "sqlite:///${output_dir}/mlflow.db"
    experiment: str = "advirl"
    skip_finished: bool = True
    timeout: float = 5.0
    outage: float = 120.0
    report: bool = True
    report_runs: ReportRuns = ReportRuns.sweep


@dataclass
class Config:
    env: Any = MISSING
    attacker: Any = MISSING
    defence: Any = MISSING
    learner: Any = MISSING
    evaluator: Any = MISSING
    delta: float = 0.1
    epsilon: float = 1.0
    seed: int = 0
    n_demos: int = 1000
    expert: ExpertConf = field(default_factory=ExpertConf)
    figures: str = "full"  # full | compact | false; a sweep logs at least the compact picture
    verbose: bool = False  # in a sweep, print each point's summary and errors as they happen
    trusted_targets: bool = False
    trusted_packages: list[str] = field(default_factory=list)  # packages whose _target_s are allowed, besides advirl
    output_dir: str = "mlruns"  # everything advirl writes, relative to the launch directory
    cache: CacheConf = field(default_factory=CacheConf)
    tracking: TrackingConf = field(default_factory=TrackingConf)
    detect: Any = None  # +detect=default adds detection (needs advirl[detect])


SCHEMAS: dict[str, dict[str, type]] = {
    "env": {"cliffworld": CliffWorldConf, "gridworld": GridWorldConf, "open_grid": OpenGridConf},
    "attacker": {
        "qclp": QCLPConf,
        "split": SplitConf,
        "learner_aware": LearnerAwareConf,
        "random": RandomConf,
        "none": NoAttackConf,
    },
    "defence": {
        "none": NoDefenceConf,
        "trimmed_mean": TrimmedMeanConf,
        "median_of_means": MedianOfMeansConf,
        "geometric_median": GeometricMedianConf,
        "spectral_filter": SpectralFilterConf,
        "likelihood_filter": LikelihoodFilterConf,
        "partition": PartitionConf,
    },
    "learner": {
        "maxent": MaxEntConf,
        "robust_maxent": RobustMaxEntConf,
        "bayesian": BayesianConf,
        "projection": ProjectionConf,
    },
    "evaluator": {"default": EvaluatorConf},
    "detect": {"default": DetectConf},
}
#: Where the schemas live in Hydra's ConfigStore: ``schema/<group>/<name>``, outside the config
#: groups, so that none is a member (``attacker=schema_qclp`` is no option) and ``--help``
#: lists only real ones. A member's YAML file names its schema first in its defaults list:
#: ``- /schema/attacker/qclp@_here_``.
SCHEMA_GROUP = "schema"


def register() -> None:
    """Store the schemas in Hydra's ConfigStore (idempotent)."""
    cs = ConfigStore.instance()
    cs.store(name="schema_config", node=Config)
    for group, members in SCHEMAS.items():
        for name, node in members.items():
            cs.store(group=f"{SCHEMA_GROUP}/{group}", name=name, node=node)


register()
