"""Defences: map the mixed demonstrations to the feature estimate (and fit) the learner gets.

Members of the ``defence`` config group: ``none``, ``trimmed_mean``, ``median_of_means``,
``geometric_median`` (robust means, :mod:`~advirl.defences.robust_mean`), ``spectral_filter``,
``likelihood_filter`` (:mod:`~advirl.defences.filters`) and ``partition``
(:mod:`~advirl.defences.partition`).
"""

from advirl.defences.base import Defence, Defended, NoDefence
from advirl.defences.filters import LikelihoodFilter, SpectralFilter
from advirl.defences.metrics import defence_metrics
from advirl.defences.partition import Partition
from advirl.defences.robust_mean import GeometricMedian, MedianOfMeans, TrimmedMean

__all__ = [
    "Defence",
    "Defended",
    "GeometricMedian",
    "LikelihoodFilter",
    "MedianOfMeans",
    "NoDefence",
    "Partition",
    "SpectralFilter",
    "TrimmedMean",
    "defence_metrics",
]
