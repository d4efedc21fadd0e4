"""Range checks of an experiment point's top-level values: pure Python, run before any work.

Each error names its key and the value given, so that the shell user sees at once which
override to fix.
"""

from __future__ import annotations

import numbers

from advirl.errors import ConfigError


def check_point(delta: float, epsilon: float, n_demos: int, expert_alpha: float, seed: int = 0) -> None:
    """Raise :class:`~advirl.errors.ConfigError` for a value outside its range."""
    if not 0.0 <= delta <= 1.0:
        raise ConfigError(f"delta={delta}: the contamination ratio must lie in [0, 1]")
    if not epsilon >= 0.0:
        raise ConfigError(f"epsilon={epsilon}: the stealth budget must be >= 0")
    if epsilon == float("inf"):
        raise ConfigError(f"epsilon={epsilon}: the stealth budget must be finite (a large one leaves the attack free)")
    if not n_demos >= 1:
        raise ConfigError(f"n_demos={n_demos}: needs at least 1 demonstration")
    if not expert_alpha > 0:
        raise ConfigError(f"expert.alpha={expert_alpha}: the soft expert's temperature must be > 0")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ConfigError(f"seed={seed}: the seed must be a non-negative integer")
