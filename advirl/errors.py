"""Errors that carry a message meant for the user: what was wrong and what would fix it.

The app prints these as one line (no traceback) and exits non-zero; set
``HYDRA_FULL_ERROR=1`` to see the full traceback.
"""

import sys


class AdvirlError(Exception):
    """Base class of advirl's user-facing errors."""


class ConfigError(AdvirlError, ValueError):
    """A configuration value is out of range or inconsistent."""


class InfeasibleBudgetError(AdvirlError, ValueError):
    """The attack budget ε is below the smallest feature distance the dynamics allow."""

    def __init__(self, epsilon: float, epsilon_min: float, norm: float):
        self.epsilon, self.epsilon_min = epsilon, epsilon_min
        super().__init__(
            f"epsilon={epsilon:g} is infeasible: no policy's features come within it of the expert's "
            f"empirical features (epsilon_min={epsilon_min:.6g} in the L{norm:g} norm); "
            f"use epsilon >= {epsilon_min:.6g}"
        )


class SolverError(AdvirlError, RuntimeError):
    """A convex solver failed or returned an inaccurate solution."""


class LearnerDivergedError(AdvirlError, RuntimeError):
    """The IRL learner produced non-finite or exploding weights."""


class LearnerInputError(AdvirlError, ValueError):
    """A learner was handed what it cannot learn from, or a defence or metric that does not apply to it."""


class RunNotWrittenError(AdvirlError, RuntimeError):
    """A point's run could not be written to the tracking store."""


class StoreUnreachableError(AdvirlError, RuntimeError):
    """The tracking store did not answer for longer than ``tracking.outage`` allows."""


def one_line(err: BaseException) -> str:
    """The innermost message of an error, on one line. Hydra's ``InstantiationException``
    wraps what a stage's constructor raised, which names the value to fix: it is unwrapped."""
    hydra_errors = sys.modules.get("hydra.errors")  # none can have been raised before Hydra is imported
    wrapper = hydra_errors.InstantiationException if hydra_errors is not None else ()
    while isinstance(err, wrapper) and err.__cause__ is not None:
        err = err.__cause__
    return " ".join(str(err).split()) or type(err).__name__
