"""Bayesian IRL (Ramachandran & Amir, IJCAI 2007), finite horizon, linear reward ``r = φw``.

The demonstrator is modelled as Boltzmann-rational in the optimal Q-values of the reward:

    π^β_t(a | s; w) = exp(β Q*_t(s, a; w)) / Σ_b exp(β Q*_t(s, b; w)),

with ``Q*`` from finite-horizon value iteration on ``φw`` under the known dynamics, so with
``n_t(s, a)`` the demonstrations' counts of action ``a`` in state ``s`` at step ``t``,

    log p(D | w) = β Σ_{t,s,a} n_t(s,a) Q*_t(s,a; w) − Σ_{t,s} n_t(s) log Σ_b exp(β Q*_t(s,b; w)).

Priors: ``gaussian`` (``w ~ N(0, σ²I)``) or ``box`` (``w`` uniform on ``[−σ, σ]^d``), with
``σ`` = ``prior_scale``. A constant added to every reward shifts ``Q*_t`` by the same amount
for every action, and the rewards of states no demonstration can reach move no
``Q*`` the data see, so along those directions only the prior speaks.

Sampler: random-walk Metropolis–Hastings (the continuous form of PolicyWalk's walk on a
grid), ``chains`` chains whose value iterations run as one batch, each started from its own
draw of the prior. During ``warmup`` each chain's proposal ``N(0, s² Σ)`` adapts:
``log s`` by Robbins–Monro towards an acceptance rate of 0.234, ``Σ`` to the covariance of
the warmup draws so far (pooled over chains, from the second quarter of the warmup on):
Haario et al.'s adaptive Metropolis, stopped at the end of the warmup.
The proposal is then frozen, so the ``samples`` kept from each chain are an exact MH chain.

What it hands back: ``ŵ``, the posterior mean over every chain's kept draws, whose greedy
(or soft) policy the evaluator deploys; the relearned policy is the model's own,
``π^β`` of ``ŵ``. Metrics: the acceptance rate after warmup, the largest split-R̂ and the
smallest effective sample size over the coordinates (:mod:`advirl.learners.mcmc`).

Randomness: the chains draw from a generator seeded by ``seed`` and a hash of the data,
so the same data give the same chains in any process, and different data other chains.
"""

from __future__ import annotations

import hashlib
import time
from typing import TYPE_CHECKING

import numpy as np

from advirl.learners.base import Learner, LearnerResult, check_mu_hats
from advirl.learners.mcmc import effective_sample_size, split_rhat
from advirl.mdp import TabularMDP
from advirl.planning import feature_expectation, optimal_q_values

if TYPE_CHECKING:
    from advirl.data import Trajectories

PRIORS = ("gaussian", "box")


def _log_sum_exp(z: np.ndarray) -> np.ndarray:
    """``log Σ_a exp z`` over axis 1 (scipy's logsumexp costs 15× more at these sizes)."""
    top = z.max(axis=1)
    return top + np.log(np.exp(z - top[:, None]).sum(axis=1))


#: The acceptance rate the warmup aims at (optimal for random-walk proposals in many dimensions).
TARGET_ACCEPTANCE = 0.234


def action_counts(mdp: TabularMDP, demos: Trajectories) -> np.ndarray:
    """``n_t(a, s)``: how often the demonstrations take ``a`` in ``s`` at step ``t``, ``(T, A, S)``."""
    T = demos.horizon
    if mdp.horizon != T or demos.states.max(initial=0) >= mdp.n_states or demos.actions.max(initial=0) >= mdp.n_actions:
        raise ValueError(
            f"demonstrations: expected horizon {mdp.horizon} with states < {mdp.n_states} and actions < "
            f"{mdp.n_actions}, got horizon {T}"
        )
    counts = np.zeros((T, mdp.n_actions, mdp.n_states))
    steps = np.broadcast_to(np.arange(T), demos.actions.shape)
    np.add.at(counts, (steps, demos.actions, demos.states[:, :-1]), 1.0)
    return counts


class BayesianIRL(Learner):
    """Bayesian IRL by Metropolis–Hastings (module docstring).

    Args:
        beta: ``β > 0``, the demonstrator's rationality.
        prior: ``"gaussian"`` or ``"box"``.
        prior_scale: ``σ > 0``.
        chains: number of chains, ``≥ 2`` (R̂ needs two).
        samples: draws kept per chain after warmup.
        warmup: adaptation draws per chain, discarded.
        thin: keep every ``thin``-th draw.
        seed: mixed with a hash of the data to seed the chains.
    """

    name = "bayesian"
    needs_demonstrations = True

    def __init__(
        self,
        beta: float = 1.0,
        prior: str = "gaussian",
        prior_scale: float = 1.0,
        chains: int = 2,
        samples: int = 2000,
        warmup: int = 2000,
        thin: int = 1,
        seed: int = 0,
    ):
        if prior not in PRIORS:
            raise ValueError(f"learner.prior: must be one of {PRIORS}, got {prior!r}")
        for key, value in [("beta", beta), ("prior_scale", prior_scale)]:
            if not value > 0:
                raise ValueError(f"learner.{key}: must be > 0, got {value}")
        if not chains >= 2:
            raise ValueError(f"learner.chains: R-hat needs at least 2 chains, got {chains}")
        for key, value in [("samples", samples), ("warmup", warmup), ("thin", thin)]:
            if not value >= 1:
                raise ValueError(f"learner.{key}: must be >= 1, got {value}")
        self.beta, self.prior, self.prior_scale = float(beta), prior, float(prior_scale)
        self.chains, self.samples, self.warmup, self.thin = int(chains), int(samples), int(warmup), int(thin)
        self.seed = int(seed)

    def fit(self, mdp: TabularMDP, mu_hat: np.ndarray, demos: Trajectories | None = None) -> LearnerResult:
        if demos is None:
            self.refuse(
                "learns from the demonstrations' state-action pairs, and was handed a feature estimate alone; "
                "use defence=none, spectral_filter or likelihood_filter"
            )
        start = time.perf_counter()
        mdp = mdp.without_reward()
        mu_hat = check_mu_hats(mdp, np.asarray(mu_hat, dtype=float)[None])[0]
        counts = action_counts(mdp, demos)
        draws, accepted = self._sample(mdp, counts)
        w = draws.reshape(-1, mdp.n_features).mean(axis=0)
        policy = self.boltzmann_policy(mdp, w)
        return LearnerResult(
            weights=w,
            reward=mdp.features @ w,
            policy=policy,
            iterations=self.samples,
            gap=float(np.abs(mu_hat - feature_expectation(mdp, policy)).max()),
            converged=bool(split_rhat(draws).max() <= 1.01),
            trace=[],
            seconds=time.perf_counter() - start,
            metrics={
                "acceptance": accepted,
                "rhat": float(split_rhat(draws).max()),
                "ess": float(effective_sample_size(draws).min()),
            },
        )

    def boltzmann_policy(self, mdp: TabularMDP, w: np.ndarray) -> np.ndarray:
        """``π^β`` of ``w``, shape ``(T, S, A)``."""
        z = self.beta * optimal_q_values(mdp, (mdp.features @ w)[:, None])[..., 0]  # (T, A, S)
        return np.exp(z - _log_sum_exp(z)[:, None]).transpose(0, 2, 1)

    def log_likelihood(self, mdp: TabularMDP, counts: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """``log p(D | w)`` for each row of ``weights`` ``(K, d)``, from the counts ``(T, A, S)``."""
        z = self.beta * optimal_q_values(mdp, mdp.features @ weights.T)  # (T, A, S, K)
        visits = counts.sum(axis=1)  # (T, S)
        chosen = np.tensordot(counts, z, axes=([0, 1, 2], [0, 1, 2]))
        return chosen - np.tensordot(visits, _log_sum_exp(z), axes=([0, 1], [0, 1]))

    def log_prior(self, weights: np.ndarray) -> np.ndarray:
        """``log p(w)`` up to a constant, for each row of ``weights``."""
        if self.prior == "gaussian":
            return -0.5 * np.sum(weights**2, axis=1) / self.prior_scale**2
        return np.where(np.all(np.abs(weights) <= self.prior_scale, axis=1), 0.0, -np.inf)

    def _prior_draws(self, rng: np.random.Generator, n: int) -> np.ndarray:
        if self.prior == "gaussian":
            return rng.normal(0.0, self.prior_scale, size=(self.chains, n))
        return rng.uniform(-self.prior_scale, self.prior_scale, size=(self.chains, n))

    def _rng(self, counts: np.ndarray) -> np.random.Generator:
        digest = np.frombuffer(hashlib.sha256(counts.tobytes()).digest(), dtype=np.uint32)
        return np.random.default_rng(np.random.SeedSequence([self.seed, *digest.tolist()]))

    def _sample(self, mdp: TabularMDP, counts: np.ndarray) -> tuple[np.ndarray, float]:
        """The kept draws ``(chains, samples, d)`` and the acceptance rate after warmup."""
        rng = self._rng(counts)
        d, chains = mdp.n_features, self.chains
        current: np.ndarray = self._prior_draws(rng, d)
        log_post = self.log_likelihood(mdp, counts, current) + self.log_prior(current)
        log_scale = np.full(chains, np.log(2.38 / np.sqrt(d)))
        root: np.ndarray = np.eye(d) * self.prior_scale  # the proposal's covariance is s² · root rootᵀ
        mean, scatter, seen = np.zeros(d), np.zeros((d, d)), 0
        kept = np.empty((chains, self.samples, d))
        accepted = 0
        total = self.warmup + self.samples * self.thin
        for i in range(total):
            proposal = current + np.exp(log_scale)[:, None] * rng.standard_normal((chains, d)) @ root.T
            prior = self.log_prior(proposal)
            proposed = np.full(chains, -np.inf)
            finite = np.isfinite(prior)
            if finite.any():
                proposed[finite] = self.log_likelihood(mdp, counts, proposal[finite]) + prior[finite]
            accept = np.log(rng.random(chains)) < proposed - log_post
            current = np.where(accept[:, None], proposal, current)
            log_post = np.where(accept, proposed, log_post)
            if i < self.warmup:
                log_scale += (accept - TARGET_ACCEPTANCE) / np.sqrt(i + 1.0)
                if i >= self.warmup // 4:
                    for row in current:  # Welford's running mean and scatter, pooled over chains
                        seen += 1
                        delta = row - mean
                        mean += delta / seen
                        scatter += np.outer(delta, row - mean)
                    if seen > d and (i + 1) % 50 == 0:
                        covariance = scatter / (seen - 1) + 1e-10 * self.prior_scale**2 * np.eye(d)
                        root = np.linalg.cholesky(covariance)
                continue
            accepted += int(accept.sum())
            j, r = divmod(i - self.warmup, self.thin)
            if r == self.thin - 1:
                kept[:, j] = current
        return kept, accepted / (chains * self.samples * self.thin)
