"""What a defence did on one point, measured against the truth the defence was not told."""

from __future__ import annotations

import numpy as np

from advirl.defences.base import Defended
from advirl.mdp import TabularMDP
from advirl.planning import occupancy


def reachable_groups(group_count: int, n_adversarial: int) -> int:
    """``m = min(k, 2n)``: how many of ``k`` groups can differ between the poisoned data and
    the clean data when ``n`` expert demonstrations were *replaced* by the adversary's (as
    :func:`advirl.data.mix` does): up to ``n`` groups gained an adversarial demonstration
    and up to ``n`` others lost an expert one."""
    return min(group_count, 2 * n_adversarial)


def certified_states(defended: Defended, n_adversarial: int) -> np.ndarray:
    """``(T, S)``: where a partition's vote is certified, ``margin > 2m``
    (:mod:`advirl.defences.partition`): the deployed action there is the one the same
    partition votes for on the clean data, whatever the adversary's trajectories."""
    assert defended.vote_margin is not None and defended.group_count is not None
    return defended.vote_margin > 2 * reachable_groups(defended.group_count, n_adversarial)


def defence_metrics(mdp: TabularMDP, defended: Defended, is_adversarial: np.ndarray) -> dict[str, float]:
    """Filter precision, recall and kept fraction; a partition's certified fraction.

    ``filter_precision`` is the adversarial share of the dropped trajectories and
    ``filter_recall`` the dropped share of the adversarial ones; each is NaN when its
    denominator is empty (nothing dropped, or ``δ = 0``). ``certified_fraction`` is the
    deployed policy's share of visits at :func:`certified_states`, with
    ``m = min(k, 2·n_adversarial)`` groups that can differ from the clean data's
    (:func:`reachable_groups`); ``partition_groups_touched`` counts the groups the
    adversary's trajectories did reach.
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
        visits = occupancy(mdp, defended.deployed_policy)[0]
        certified = certified_states(defended, int(adv.sum()))
        out["certified_fraction"] = float((visits * certified).sum() / mdp.horizon)
        out["partition_groups"] = float(len(np.unique(defended.groups)))
        out["partition_groups_touched"] = float(len(np.unique(defended.groups[adv])))
    return out
