"""Bayesian IRL (Ramachandran & Amir, IJCAI 2007), finite horizon, linear reward ``r = φw``.

The demonstrator is modelled as Boltzmann-rational in the optimal Q-values of the reward:

    π^β_t(a | s; w) = exp(β Q*_t(s, a; w)) / Σ_b exp(β Q*_t(s, b; w)),

with ``Q*`` from finite-horizon value iteration on ``φw`` under the known dynamics, so with
``n_t(s, a)`` the demonstrations' counts of action ``a`` in state ``s`` at step ``t``,

    log p(D | w) = β Σ_{t,s,a} n_t(s,a) Q*_t(s,a; w) − Σ_{t,s} n_t(s) log Σ_b exp(β Q*_t(s,b; w)).

``likelihood="soft"`` (``learner=bayesian_maxent``) takes the demonstrator to be MaxEnt
IRL's own model instead: the same formula with the *soft* values of temperature ``1/β``,
``Q_t(s,a) = r(s) + γ Σ_s' P(s'|s,a) V_{t+1}(s')``, ``V_t(s) = (1/β) log Σ_a exp(β Q_t(s,a))``,
so that ``π^β`` is soft value iteration's policy at ``α = 1/β``. It is smooth in ``w``. On a
deterministic world (any ``γ ≤ 1``, start and ``β``) a trajectory's log-likelihood is
``β [Σ_t r(s_t) − V_0(s_0) + (γ − 1) Σ_{t≥1} V_t(s_t)]`` with every ``V_t`` convex in ``w``: the
posterior is log-concave. With ``γ = 1``, ``β = 1`` and one start state it is MaxEnt's own
objective ``N (w·μ̂ − log Z(w))``, and the mode under the Gaussian prior is MaxEnt's fit with
``l2 = 1/(N σ²)``. Under ``Q*``, which is piecewise linear in ``w``, the likelihood is
log-concave only piece by piece, and its posterior can have many modes: on Four Rooms its
chains do not mix (docs/guide/learners.md).

Priors: ``gaussian`` (``w ~ N(0, σ²I)``) or ``box`` (``w`` uniform on ``[−σ, σ]^d``), with
``σ`` = ``prior_scale``. A constant added to every reward shifts ``Q*_t`` by the same amount
for every action, and the rewards of states no policy reaches within the horizon move no
``Q*`` the data see, so along those directions only the prior speaks.

Inside the box HMC moves by :func:`reflected`: a straight path that meets a face is
reflected off it, as a billiard ball, instead of the move being rejected. The map is
volume-preserving and reversible, so the accept test keeps the posterior exact (Neal,
"MCMC using Hamiltonian dynamics", 2011, §5.1; Afshar & Domke, "Reflection, refraction,
and Hamiltonian Monte Carlo", NeurIPS 2015). With rejection, a posterior whose mode lies
on the faces froze the chains started there (CliffWorld, ``prior_scale=3``: 19 of 28
coordinates of the mode on a face, almost every proposal rejected, HMC's step size tuned
to 2e-16). Random-walk MH rejects a proposal outside the box: its scale adapts down
instead (a reflected walk's scale grew across a near-flat box until it bounced a hundred
times a move).

Start and metric. Both samplers start from a Laplace approximation: the posterior mode
``ŵ_MAP`` (L-BFGS-B on the log posterior and its gradient, below) and the Hessian ``H`` of
the negative log posterior there, by central differences of the gradient, its eigenvalues
floored at the prior's precision (``1/σ²``; ``3/σ²`` for the box), so that ``Σ = H⁻¹`` is
positive definite and no wider than the prior. Each chain starts from its own draw of
the approximation ``N(ŵ_MAP, Σ)`` (folded into a box prior by reflection at its faces, so
a start lies inside it, not on a face), so that R̂ can tell chains
that have not mixed (from twice as far, HMC's step sizes collapsed on Four Rooms).

Samplers (``sampler``), ``chains`` chains whose value iterations run as one batch; during
``warmup`` each chain adapts its step size, which is then frozen, so the ``samples`` kept
from each chain are an exact Markov chain for the posterior:

* ``hmc``, Hamiltonian Monte Carlo with the metric ``Σ`` (momenta ``p ~ N(0, Σ⁻¹)``):
  ``leapfrog_steps`` leapfrog steps with the gradient of the log posterior, each chain's
  step size jittered by ±10% and tuned in the warmup by dual averaging towards an
  acceptance probability of 0.8. Two warmup windows (15–40% and 40–85%) may replace the
  metric by their draws' within-chain covariance (shrunk towards the current metric),
  when a window holds more draws than coordinates and ``WINDOW_ESS`` effective draws of
  each. Inside the box prior the dynamics follow the likelihood alone, and each
  leapfrog position step is reflected at the faces.
* ``mh``, random-walk Metropolis–Hastings, the continuous form of PolicyWalk's walk on a
  grid: proposals ``N(0, s² Σ)``, ``log s`` adapted towards an acceptance rate of 0.234.

The gradient. ``Q*`` is piecewise linear in ``w``; away from ties (almost everywhere)
``∂ log p(D|w) / ∂Q*_t(s,a) = c_t(s,a) = β (n_t(s,a) − n_t(s) π^β_t(a|s))``, and the chain rule
through ``Q*_t(s,a) = r(s) + γ Σ_s' P(s'|s,a) Q*_{t+1}(s', a*_{t+1}(s'))`` pushes these
weights forward in time like an occupancy: ``F_0 = c_0``,
``F_t(s,a) = c_t(s,a) + 1[a = a*_t(s)] · γ Σ_{s',a'} P(s|s',a') F_{t−1}(s',a')``, and
``∇_r = Σ_t Σ_a F_t(·, a)``, ``∇_w = Φᵀ∇_r``: one forward pass after the backward one. The
soft likelihood's gradient is the same pass with ``π^β_t(a|s)`` in place of ``1[a = a*_t(s)]``
(``∂V_t(s)/∂Q_t(s,a) = π^β_t(a|s)``), exact everywhere.

What it hands back: ``ŵ``, the posterior mean over every chain's kept draws, whose greedy
(or soft) policy the evaluator deploys; the relearned policy is the model's own,
``π^β`` of ``ŵ``. Metrics: the acceptance rate after warmup (HMC: the mean acceptance
probability), the largest split-R̂ and the smallest effective sample size over the
weights (:mod:`advirl.learners.mcmc`), and the frozen step size (MH: the proposal's
scale ``s``); ``converged`` is :func:`~advirl.learners.mcmc.mixed` (split-R̂ ≤ 1.05 and an
ESS ≥ 200 in every weight), and the trace is the chains' mean log posterior per kept draw.
A fit whose chains did not mix is flagged so (``learner_converged = 0``), and the transfer
report leaves it out of its tables and verdicts, counting it.

Randomness: the chains draw from a generator seeded by ``seed`` and a hash of the data,
so the same data give the same chains in any process, and different data other chains.
"""

from __future__ import annotations

import hashlib
import time
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from scipy.optimize import minimize

from advirl.learners.base import Learner, LearnerResult, check_mu_hats
from advirl.learners.mcmc import effective_sample_size, mixed, split_rhat
from advirl.mdp import TabularMDP
from advirl.planning import feature_expectation, optimal_q_values, soft_q_values

if TYPE_CHECKING:
    from advirl.data import Trajectories

PRIORS = ("gaussian", "box")
#: The demonstrator's model: Boltzmann in ``Q*`` (Ramachandran & Amir), or in the soft ``Q`` (MaxEnt's).
LIKELIHOODS = ("optimal", "soft")


#: Columns of one batched value iteration while the Hessian is differenced.
HESSIAN_BATCH = 32


def _softmax(z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``log Σ_a exp z`` over axis 1 and the softmax itself (scipy's logsumexp costs 15×
    more at these sizes)."""
    top = z.max(axis=1, keepdims=True)
    e = np.exp(z - top)
    total = e.sum(axis=1, keepdims=True)
    return (top + np.log(total))[:, 0], e / total


SAMPLERS = ("hmc", "mh")
#: The acceptance rates the warmups aim at: optimal for random-walk proposals in many
#: dimensions, and Stan's default for HMC.
TARGET_ACCEPTANCE = {"mh": 0.234, "hmc": 0.8}
#: HMC's metric windows, as fractions of the warmup, and the effective draws of every
#: coordinate a window needs before its covariance replaces the metric.
WINDOWS = ((0.15, 0.4), (0.4, 0.85))
WINDOW_ESS = 20
#: A reflected path that meets this many faces times ``d`` in one move, or more, is rejected.
REFLECTIONS = 50
#: How far the chains start from the mode, in the Laplace approximation's standard deviations.
DISPERSION = 1.0


def action_counts(mdp: TabularMDP, demos: Trajectories) -> np.ndarray:
    """``n_t(a, s)``: how often the demonstrations take ``a`` in ``s`` at step ``t``, ``(T, A, S)``."""
    T = demos.horizon
    top_state, top_action = demos.states.max(initial=0), demos.actions.max(initial=0)
    if mdp.horizon != T or top_state >= mdp.n_states or top_action >= mdp.n_actions:
        raise ValueError(
            f"demonstrations: expected horizon {mdp.horizon}, states < {mdp.n_states} and actions < "
            f"{mdp.n_actions}; got horizon {T}, states up to {top_state} and actions up to {top_action}"
        )
    counts = np.zeros((T, mdp.n_actions, mdp.n_states))
    steps = np.broadcast_to(np.arange(T), demos.actions.shape)
    np.add.at(counts, (steps, demos.actions, demos.states[:, :-1]), 1.0)
    return counts


class BayesianIRL(Learner):
    """Bayesian IRL by Markov chain Monte Carlo (module docstring).

    Args:
        beta: ``β > 0``, the demonstrator's rationality.
        likelihood: ``"optimal"`` (Boltzmann in ``Q*``) or ``"soft"`` (in the soft ``Q``).
        prior: ``"gaussian"`` or ``"box"``.
        prior_scale: ``σ > 0``.
        sampler: ``"hmc"`` or ``"mh"``.
        chains: number of chains, ``≥ 2`` (R̂ needs two).
        samples: draws kept per chain after warmup.
        warmup: adaptation draws per chain, discarded.
        leapfrog_steps: HMC's steps per draw.
        thin: keep every ``thin``-th draw.
        seed: mixed with a hash of the data to seed the chains.
    """

    name = "bayesian"

    def __init__(
        self,
        beta: float = 1.0,
        likelihood: str = "optimal",
        prior: str = "gaussian",
        prior_scale: float = 1.0,
        sampler: str = "hmc",
        chains: int = 2,
        samples: int = 300,
        warmup: int = 300,
        leapfrog_steps: int = 8,
        thin: int = 1,
        seed: int = 0,
    ):
        if likelihood not in LIKELIHOODS:
            raise ValueError(f"learner.likelihood: must be one of {LIKELIHOODS}, got {likelihood!r}")
        if prior not in PRIORS:
            raise ValueError(f"learner.prior: must be one of {PRIORS}, got {prior!r}")
        if sampler not in SAMPLERS:
            raise ValueError(f"learner.sampler: must be one of {SAMPLERS}, got {sampler!r}")
        for key, value in [("beta", beta), ("prior_scale", prior_scale)]:
            if not value > 0:
                raise ValueError(f"learner.{key}: must be > 0, got {value}")
        if not chains >= 2:
            raise ValueError(f"learner.chains: R-hat needs at least 2 chains, got {chains}")
        for key, value in [
            ("samples", samples),
            ("warmup", warmup),
            ("leapfrog_steps", leapfrog_steps),
            ("thin", thin),
        ]:
            if not value >= 1:
                raise ValueError(f"learner.{key}: must be >= 1, got {value}")
        self.beta, self.prior, self.prior_scale, self.sampler = float(beta), prior, float(prior_scale), sampler
        self.chains, self.samples, self.warmup, self.thin = int(chains), int(samples), int(warmup), int(thin)
        self.leapfrog_steps, self.seed, self.likelihood = int(leapfrog_steps), int(seed), likelihood

    def fit(self, mdp: TabularMDP, mu_hat: np.ndarray, demos: Trajectories | None = None) -> LearnerResult:
        if demos is None:
            self.refuse(
                "learns from the demonstrations' state-action pairs, and was handed a feature estimate alone; "
                "use defence=none, spectral_filter or likelihood_filter"
            )
        start = time.perf_counter()
        mdp = mdp.without_reward()
        mu_hat = check_mu_hats(mdp, np.asarray(mu_hat, dtype=float)[None])[0]
        chains = self._chains(mdp, action_counts(mdp, demos))
        draws = chains.draws
        w = draws.reshape(-1, mdp.n_features).mean(axis=0)
        policy = self.boltzmann_policy(mdp, w)
        rhat = float(split_rhat(draws).max())
        return LearnerResult(
            weights=w,
            reward=mdp.features @ w,
            policy=policy,
            iterations=self.samples,
            gap=float(np.abs(mu_hat - feature_expectation(mdp, policy)).max()),
            converged=mixed(draws),
            trace=chains.trace,
            seconds=time.perf_counter() - start,
            metrics={
                "acceptance": chains.acceptance,
                "rhat": rhat,
                "ess": float(effective_sample_size(draws).min()),
                "step_size": chains.step,
            },
        )

    def q_values(self, mdp: TabularMDP, rewards: np.ndarray) -> np.ndarray:
        """The likelihood's ``Q_t(s, a)`` of a batch of state rewards ``(S, K)``: ``Q*``, or the
        soft ``Q`` at temperature ``1/β``; shape ``(T, A, S, K)``."""
        if self.likelihood == "soft":
            return soft_q_values(mdp, rewards, alpha=1.0 / self.beta)
        return optimal_q_values(mdp, rewards)

    def sample(self, mdp: TabularMDP, demos: Trajectories) -> Chains:
        """The chains of the posterior of ``w`` given ``demos`` (module docstring); ``fit``
        hands back their mean."""
        return self._chains(mdp.without_reward(), action_counts(mdp, demos))

    def _chains(self, mdp: TabularMDP, counts: np.ndarray) -> Chains:
        return (self._hmc if self.sampler == "hmc" else self._mh)(mdp, counts)

    def boltzmann_policy(self, mdp: TabularMDP, w: np.ndarray) -> np.ndarray:
        """``π^β`` of ``w``, shape ``(T, S, A)``."""
        z = self.beta * self.q_values(mdp, (mdp.features @ w)[:, None])[..., 0]  # (T, A, S)
        return _softmax(z)[1].transpose(0, 2, 1)

    def log_likelihood(self, mdp: TabularMDP, counts: np.ndarray, weights: np.ndarray) -> np.ndarray:
        """``log p(D | w)`` for each row of ``weights`` ``(K, d)``, from the counts ``(T, A, S)``."""
        return self._likelihood(mdp, counts, weights, gradient=False)[0]

    def log_likelihood_gradient(
        self, mdp: TabularMDP, counts: np.ndarray, weights: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``log p(D | w)`` and its gradient in ``w`` (module docstring), ``(K,)`` and ``(K, d)``."""
        value, grad = self._likelihood(mdp, counts, weights, gradient=True)
        assert grad is not None
        return value, grad

    def _likelihood(
        self, mdp: TabularMDP, counts: np.ndarray, weights: np.ndarray, gradient: bool
    ) -> tuple[np.ndarray, np.ndarray | None]:
        q = self.q_values(mdp, mdp.features @ weights.T)  # (T, A, S, K)
        z = self.beta * q
        visits = counts.sum(axis=1)  # (T, S)
        normaliser, pi = _softmax(z)  # (T, S, K), (T, A, S, K)
        value = np.tensordot(counts, z, axes=([0, 1, 2], [0, 1, 2])) - np.tensordot(visits, normaliser, axes=2)
        if not gradient:
            return value, None
        T, A, S, K = q.shape
        c = self.beta * (counts[..., None] - visits[:, None, :, None] * pi)
        # ∂V_t(s)/∂Q_t(s, a): the greedy action's indicator for Q*, the policy itself for the soft Q.
        choice = pi if self.likelihood == "soft" else np.arange(A)[:, None, None] == q.argmax(axis=1)[:, None]
        flow = c[0]
        grad_r = flow.sum(axis=0)
        for t in range(1, T):
            inflow = mdp.discount * (mdp.inflow_by_action @ flow.reshape(A * S, K))  # (S, K)
            flow = c[t] + choice[t] * inflow
            grad_r += flow.sum(axis=0)
        return value, (mdp.features.T @ grad_r).T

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

    def _keep(self, i: int) -> int | None:
        """The slot of draw ``i`` among the kept ones, or ``None`` (warmup, or thinned away)."""
        if i < self.warmup:
            return None
        j, r = divmod(i - self.warmup, self.thin)
        return j if r == self.thin - 1 else None

    def _posterior(self, mdp: TabularMDP, counts: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The log posterior of each row of ``w`` ``(K, d)`` and the gradient of the log density
        the dynamics follow: the likelihood's and the Gaussian prior's (a box has none inside)."""
        value, grad = self.log_likelihood_gradient(mdp, counts, w)
        if self.prior == "gaussian":
            grad = grad - w / self.prior_scale**2
        return value + self.log_prior(w), grad

    def _laplace(self, mdp: TabularMDP, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The posterior mode and a square root ``R`` of ``Σ = H⁻¹`` (``Σ = R Rᵀ``; module docstring)."""
        d = mdp.n_features

        def negative(w: np.ndarray) -> tuple[float, np.ndarray]:
            value, grad = self._posterior(mdp, counts, w[None])
            return -float(value[0]), -grad[0]

        bound = self.prior_scale if self.prior == "box" else None
        mode = minimize(
            negative, np.zeros(d), jac=True, method="L-BFGS-B", bounds=[(-bound, bound) if bound else (None, None)] * d
        ).x
        h = 1e-4 * self.prior_scale
        steps = np.concatenate([mode + h * np.eye(d), mode - h * np.eye(d)])
        grads = np.concatenate(
            [self._posterior(mdp, counts, steps[i : i + HESSIAN_BATCH])[1] for i in range(0, 2 * d, HESSIAN_BATCH)]
        )
        hessian = -(grads[:d] - grads[d:]) / (2 * h)
        values, vectors = np.linalg.eigh(0.5 * (hessian + hessian.T))
        floor = (1.0 if self.prior == "gaussian" else 3.0) / self.prior_scale**2
        return mode, vectors / np.sqrt(np.maximum(values, floor))

    def _start(self, mdp: TabularMDP, counts: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Each chain's start, a draw of the Laplace approximation, and the metric's root."""
        mode, root = self._laplace(mdp, counts)
        start = mode + DISPERSION * rng.standard_normal((self.chains, mdp.n_features)) @ root.T
        if self.prior == "box":
            start = fold(start, self.prior_scale)
        return start, root

    def _move(
        self, w: np.ndarray, velocity: np.ndarray, duration: np.ndarray, root: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """HMC's position step ``w + t R v`` for each chain, reflected at a box prior's faces
        (:func:`reflected`), and the velocity at the end."""
        if self.prior == "box":
            return reflected(w, velocity, root, self.prior_scale, duration)
        return w + duration * (velocity @ root.T), velocity

    def _hmc(self, mdp: TabularMDP, counts: np.ndarray) -> Chains:
        rng = self._rng(counts)
        w, root = self._start(mdp, counts, rng)
        log_post, grad = self._posterior(mdp, counts, w)
        tuner = _DualAveraging(np.full(self.chains, np.log(0.5)))
        kept = np.empty((self.chains, self.samples, mdp.n_features))
        trace: list[float] = []
        windows = [(int(a * self.warmup), int(b * self.warmup)) for a, b in WINDOWS]
        window: list[np.ndarray] = []
        accepted, log_step = 0.0, tuner.log_step
        for i in range(self.warmup + self.samples * self.thin):
            step = (np.exp(log_step) * rng.uniform(0.9, 1.1, size=self.chains))[:, None]
            p = rng.standard_normal(w.shape)  # in the whitened coordinates w = R x
            energy = -log_post + 0.5 * np.sum(p**2, axis=1)
            x, momentum = w, p + 0.5 * step * (grad @ root)
            for leap in range(self.leapfrog_steps):
                x, momentum = self._move(x, momentum, step, root)
                proposed, g = self._posterior(mdp, counts, x)
                momentum = momentum + (0.5 if leap == self.leapfrog_steps - 1 else 1.0) * step * (g @ root)
            gain = energy - (-proposed + 0.5 * np.sum(momentum**2, axis=1))
            probability = np.where(np.isfinite(gain), np.exp(np.minimum(gain, 0.0)), 0.0)
            accept = rng.random(self.chains) < probability
            w = np.where(accept[:, None], x, w)
            log_post, grad = np.where(accept, proposed, log_post), np.where(accept[:, None], g, grad)
            if i < self.warmup:
                log_step = tuner.update(probability)
                for begin, end in windows:
                    window += [w] if begin <= i < end else []
                    if i == end - 1:
                        adopted = _window_root(np.stack(window, axis=1), root)
                        if adopted is not None:
                            root = adopted
                            tuner = _DualAveraging(tuner.log_step)
                        window = []
                log_step = tuner.averaged if i == self.warmup - 1 else log_step
                continue
            accepted += float(probability.mean())
            slot = self._keep(i)
            if slot is not None:
                kept[:, slot] = w
                trace.append(float(log_post.mean()))
        return Chains(kept, accepted / (self.samples * self.thin), trace, float(np.exp(log_step).mean()))

    def _mh(self, mdp: TabularMDP, counts: np.ndarray) -> Chains:
        rng = self._rng(counts)
        current, root = self._start(mdp, counts, rng)
        log_post = self.log_likelihood(mdp, counts, current) + self.log_prior(current)
        log_scale = np.full(self.chains, np.log(2.38 / np.sqrt(mdp.n_features)))
        kept = np.empty((self.chains, self.samples, mdp.n_features))
        trace: list[float] = []
        accepted = 0
        for i in range(self.warmup + self.samples * self.thin):
            proposal = current + np.exp(log_scale)[:, None] * rng.standard_normal(current.shape) @ root.T
            prior = self.log_prior(proposal)
            proposed = np.full(self.chains, -np.inf)
            finite = np.isfinite(prior)
            if finite.any():
                proposed[finite] = self.log_likelihood(mdp, counts, proposal[finite]) + prior[finite]
            accept = np.log(rng.random(self.chains)) < proposed - log_post
            current = np.where(accept[:, None], proposal, current)
            log_post = np.where(accept, proposed, log_post)
            if i < self.warmup:
                log_scale += (accept - TARGET_ACCEPTANCE["mh"]) / np.sqrt(i + 1.0)
                continue
            accepted += int(accept.sum())
            slot = self._keep(i)
            if slot is not None:
                kept[:, slot] = current
                trace.append(float(log_post.mean()))
        return Chains(kept, accepted / (self.chains * self.samples * self.thin), trace, float(np.exp(log_scale).mean()))


def reflected(
    w: np.ndarray, velocity: np.ndarray, root: np.ndarray, bound: float, duration: np.ndarray | float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Move each row of ``w`` ``(K, d)`` along ``R v`` for ``duration`` (a scalar, or one per
    row) inside the box ``|w_k| ≤ bound``, reflecting off every face it meets; return the end
    and the final ``v``.

    In the whitened coordinates ``q`` (``w = R q``) the path is straight with velocity ``v``,
    and the face ``w_k = ±bound`` is the hyperplane with normal ``a = R[k]``: at the time the
    path meets it, ``v ← v − 2 (a·v / a·a) a`` (a specular reflection, ``|v|`` kept), and the
    path goes on for the time left. The map ``(q, v) → (q', v')`` is volume-preserving, and
    reversed by flipping ``v'``: so a sampler's accept test stays exact. A path that meets
    ``REFLECTIONS · d`` faces or more (a step far too long, early in a warmup) ends at NaN,
    a move the samplers reject; its reverse would be rejected alike, so that keeps them exact.
    """
    w, v = w.copy(), velocity.copy()
    left = np.broadcast_to(np.asarray(duration, dtype=float).reshape(-1), (len(w),)).copy()
    for _ in range(REFLECTIONS * w.shape[1]):
        moving = left > 0
        if not moving.any():
            break
        speed = v[moving] @ root.T  # dw/dt
        with np.errstate(divide="ignore", invalid="ignore"):
            until = np.where(
                speed > 0, (bound - w[moving]) / speed, np.where(speed < 0, (-bound - w[moving]) / speed, np.inf)
            )
        face = until.argmin(axis=1)
        first = np.maximum(until[np.arange(len(face)), face], 0.0)
        hits = first < left[moving]
        step = np.where(hits, first, left[moving])
        w[moving] += step[:, None] * speed
        rows = np.flatnonzero(moving)[hits]
        normal = root[face[hits]]  # (n, d): row k of R
        v[rows] -= (
            2 * np.sum(normal * v[rows], axis=1, keepdims=True) / np.sum(normal**2, axis=1, keepdims=True) * normal
        )
        w[rows, face[hits]] = np.sign(w[rows, face[hits]]) * bound  # on the face, not a rounding past it
        left[moving] -= step
    w[left > 0] = np.nan  # a path still bouncing: no end, and the sampler rejects the move
    return w, v


def fold(w: np.ndarray, bound: float) -> np.ndarray:
    """``w`` folded into ``[−bound, bound]`` coordinate by coordinate, as a path reflected
    at the faces would end."""
    period = 4 * bound
    shifted = np.mod(w + bound, period)
    return np.where(shifted <= 2 * bound, shifted, period - shifted) - bound


class Chains(NamedTuple):
    """A sampler's answer: the kept draws ``(chains, samples, d)``, the acceptance rate (HMC:
    the mean acceptance probability) after warmup, the chains' mean log posterior per kept
    draw, and the frozen step size (MH: the proposal's scale ``s``)."""

    draws: np.ndarray
    acceptance: float
    trace: list[float]
    step: float


class _DualAveraging:
    """Each chain's HMC step size by dual averaging towards the target acceptance
    probability (Hoffman & Gelman 2014, Algorithm 5, with their constants); the warmup
    ends on :attr:`averaged`."""

    GAMMA, T0, KAPPA = 0.05, 10.0, 0.75

    def __init__(self, log_step: np.ndarray):
        self.centre = np.log(10.0) + log_step
        self.log_step, self.averaged = log_step.copy(), log_step.copy()
        self.error, self.count = np.zeros_like(log_step), 0

    def update(self, probability: np.ndarray) -> np.ndarray:
        self.count += 1
        m = self.count
        self.error += (TARGET_ACCEPTANCE["hmc"] - probability - self.error) / (m + self.T0)
        self.log_step = self.centre - np.sqrt(m) / self.GAMMA * self.error
        weight = m**-self.KAPPA
        self.averaged = weight * self.log_step + (1 - weight) * self.averaged
        return self.log_step


def _window_root(draws: np.ndarray, root: np.ndarray) -> np.ndarray | None:
    """The metric's Cholesky factor from a window's draws ``(chains, n, d)``: their
    within-chain covariance shrunk towards the current metric ``root rootᵀ`` as Stan shrinks
    towards the identity; ``None`` (keep the current one) unless the window holds more draws
    than coordinates and at least :data:`WINDOW_ESS` effective draws of every coordinate
    (chains that have not moved would shrink the metric to their own stillness)."""
    chains, n, d = draws.shape
    if chains * n <= d or effective_sample_size(draws).min() < WINDOW_ESS:
        return None
    centred = (draws - draws.mean(axis=1, keepdims=True)).reshape(-1, d)
    shrink = 5.0 / (chains * n + 5.0)
    return np.linalg.cholesky((1 - shrink) * centred.T @ centred / (chains * n - 1) + shrink * root @ root.T)
