"""A point's stages, from its config: the checks before any work, then the instantiation.

Cheapest first, so that a bad value costs as little as possible and never leaves a run
behind: :func:`validate` checks the mandatory values, the ranges of the top-level values
and ``figures``, then the ``_target_`` names (:mod:`advirl.targets`); :func:`build_stages`
instantiates the stage groups, whose constructors validate their own settings.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, cast

from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from advirl.checks import check_point
from advirl.errors import ConfigError
from advirl.provenance import code_fingerprint, packages_fingerprint
from advirl.targets import check_targets

if TYPE_CHECKING:
    from advirl.attackers import Attacker
    from advirl.defences import Defence
    from advirl.evaluation import Evaluator
    from advirl.learners import Learner
    from advirl.mdp import TabularMDP

#: Config groups whose members are stages of a point, in the order they are built.
STAGES = ("env", "learner", "evaluator", "defence", "attacker")
#: What ``figures`` accepts; ``true`` is read as ``full``.
FIGURES = ("full", "compact", "false")


@dataclass(frozen=True)
class Stages:
    """The instantiated members of the stage groups."""

    mdp: TabularMDP
    learner: Learner
    evaluator: Evaluator
    defence: Defence
    attacker: Attacker


def validate(cfg: DictConfig) -> dict[str, Any]:
    """Check a config before any work: mandatory values, the ranges of the top-level values
    and ``figures``, then the ``_target_`` names (:mod:`advirl.targets`, which imports the
    allowed modules they name). Returns the resolved config as plain containers."""
    resolved = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True, enum_to_str=True))
    missing = sorted(missing_keys(resolved))
    if missing:
        raise ConfigError(f"{', '.join(missing)}: no value given; set it on the command line, e.g. {missing[0]}=...")
    check_point(cfg.delta, cfg.epsilon, cfg.n_demos, cfg.expert.alpha, cfg.seed)
    figure_mode(cfg.figures, multirun=False)
    check_targets(resolved, bool(cfg.trusted_targets), resolved.get("trusted_packages") or ())
    return resolved


def missing_keys(tree: Any, path: str = "") -> list[str]:
    """The keys left ``???`` in a resolved config, as ``OmegaConf.missing_keys`` names them
    (a walk over plain containers: that function, on the config itself, rebuilds its nodes)."""
    if tree == "???":
        return [path]
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, list) else ()
    found = []
    for key, value in items:
        found += missing_keys(value, f"{path}[{key}]" if isinstance(tree, list) else f"{path}.{key}".lstrip("."))
    return found


def figure_mode(value: Any, multirun: bool) -> str:
    """``figures`` as one of :data:`FIGURES`. A sweep keeps at least the compact picture
    on every run, and draws the full figure on demand (``scripts/figure.py``)."""
    mode = {"true": "full"}.get(str(value).lower(), str(value).lower())
    if mode not in FIGURES:
        raise ConfigError(f"figures={value}: must be one of {', '.join(FIGURES)}")
    return "compact" if multirun else mode


def build_world(cfg: DictConfig) -> TabularMDP:
    """Instantiate the ``env`` stage; a bad setting raises before any work is done."""
    horizon = cfg.env.get("horizon")  # None: the world's own default (open_grid: 3 * size)
    if horizon is not None and not horizon >= 1:
        raise ConfigError(f"env.horizon={horizon}: the horizon must be >= 1")
    return instantiate(cfg.env, _convert_="all")


def build_stages(cfg: DictConfig) -> Stages:
    """Instantiate every stage; a bad setting raises before any work is done."""
    mdp = build_world(cfg)
    return Stages(mdp, *(instantiate(cfg[group], _convert_="all") for group in STAGES[1:]))


def code_of(resolved: dict[str, Any]) -> str:
    """What code computes a point: advirl's, and that of the packages its config trusts."""
    return code_fingerprint() + packages_fingerprint(tuple(resolved.get("trusted_packages") or ()))
