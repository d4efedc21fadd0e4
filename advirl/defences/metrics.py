"""What a defence did on one point, measured against the truth the defence was not told."""

from __future__ import annotations

import numpy as np

from advirl.defences.base import Defended
from advirl.mdp import TabularMDP
from advirl.planning import occupancy


def defence_metrics(mdp: TabularMDP, defended: Defended, is_adversarial: np.ndarray) -> dict[str, float]:
    """Filter precision, recall and kept fraction; a partition's certified fraction.

    ``filter_precision`` is the adversarial share of the dropped trajectories and
    ``filter_recall`` the dropped share of the adversarial ones; each is NaN when its
    denominator is empty (nothing dropped, or ``δ = 0``). ``certified_fraction`` uses
    ``m = min(k, n_adversarial)`` groups the adversary can reach, and
    ``partition_groups_touched`` counts those its trajectories did reach.
    """
    adv = np.asarray(is_adversarial, dtype=bool)
    out: dict[str, float] = {}
    if defended.kept is not None:
        dropped = ~defended.kept
        hits = float((dropped & adv).sum())
        out["filter_precision"] = hits / dropped.sum() if dropped.any() else float("nan")
        out["filter_recall"] = hits / adv.sum() if adv.any() else float("nan")
        out["kept_fraction"] = float(defended.kept.mean())
    if defended.vote_margin is not None and defended.groups is not None and defended.deployed_policy is not None:
        groups = len(np.unique(defended.groups))
        reach = min(groups, int(adv.sum()))
        visits = occupancy(mdp, defended.deployed_policy)[0]
        certified = defended.vote_margin > 2 * reach
        out["certified_fraction"] = float((visits * certified).sum() / mdp.horizon)
        out["partition_groups"] = float(groups)
        out["partition_groups_touched"] = float(len(np.unique(defended.groups[adv])))
    return out
