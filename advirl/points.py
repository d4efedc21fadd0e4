"""Computing a point from its built stages, with what the process already holds.

A block of points that share their δ-free part (all δ of one world, seed, ε, attacker, N,
α) builds its stages and its attack once, and the clean references of its defence (δ = 0
with and without it) once: :class:`PointCache` holds them between the points of a process,
and its caller passes it in (a single run makes its own; a sweep's worker keeps one for
its life, :mod:`advirl.tasks`). With ``cache.enabled`` the δ-free parts and the clean
references are also kept on disk (:mod:`advirl.cache`), shared by every process.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from omegaconf import DictConfig

from advirl import tracking
from advirl.memo import BoundedCache
from advirl.run_store import RunStore
from advirl.stages import STAGES, Stages, build_stages, build_world, code_of, validate
from advirl.sweep import SweepState

if TYPE_CHECKING:
    from advirl.defences import Defence
    from advirl.experiment import Demonstrations, PointResult

#: What the δ-free part (:func:`advirl.experiment.demonstrations`) depends on.
DEMOS_KEYS = ("env", "attacker", "epsilon", "n_demos", "seed", "expert")
#: What it also depends on with an attacker that aims at the learner (a :class:`~advirl.attackers.result.Victim`).
AIMED_KEYS = ("delta", "learner", "evaluator")
#: What a clean reference (:func:`advirl.experiment.clean_return`) depends on, with its defence.
CLEAN_KEYS = ("env", "learner", "evaluator", "n_demos", "seed", "expert")


@dataclass(frozen=True)
class JobContext:
    """Where and as what a job runs, passed explicitly so that a launcher can run many jobs
    in one process without Hydra's per-job state (:func:`advirl.app.hydra_context` reads it
    from Hydra for a job Hydra runs).

    Attributes:
        multirun: whether the job is part of a sweep.
        launch_dir: where the user launched from; relative paths resolve against it.
        sweep: the sweep's parent run and FINISHED config hashes (multirun only; ``None``
            when a sweep has no parent run, e.g. launched without the callback).
        job_num: the job's number in the sweep.
        choices: the config-group choices (``env``, ``attacker``, …).
        block: ``(seed, δ)`` of every point in this job's task (all else equal; ``None``:
            this job's seed), whose fits the learner then runs in one batch; empty for a
            job run alone.
    """

    multirun: bool
    launch_dir: Path
    sweep: SweepState | None = None
    job_num: int = 0
    choices: dict[str, Any] = field(default_factory=dict)
    block: tuple[tuple[int | None, float], ...] = ()


def config_key(resolved: dict[str, Any], keys: tuple[str, ...]) -> str:
    """The part of a resolved config under ``keys``, as one string."""
    return json.dumps({k: resolved.get(k) for k in keys}, sort_keys=True, default=str)


class PointCache:
    """What a process keeps between the points it computes: the built stages, the δ-free
    parts, the clean references and the current task's batched fits (a few of each, the
    oldest going first), each world's fingerprint, and each tracking store it writes to."""

    def __init__(self) -> None:
        self.stages = BoundedCache(2)
        self.demos = BoundedCache(2)  # grown to the seeds of a task, and one more (compute)
        self.clean = BoundedCache(8)
        self.prefitted = BoundedCache(1)
        self.worlds: dict[str, str] = {}  # env config → world fingerprint
        self.stores: dict[str, RunStore] = {}

    def store(self, uri: str, outage: float) -> RunStore:
        """The store at ``uri`` (its database connection, or MLflow's client), tried for up to
        ``outage`` seconds while a tracking server does not answer."""
        if uri not in self.stores:
            self.stores[uri] = RunStore(uri, outage)
        self.stores[uri].outage = outage
        return self.stores[uri]

    def built(self, cfg: DictConfig, resolved: dict[str, Any]) -> tuple[Stages, str]:
        """The stages and the world's fingerprint, shared by the points of one block."""

        def build() -> tuple[Stages, str]:
            stages = build_stages(cfg)
            return stages, stages.mdp.fingerprint()

        return self.stages.get(config_key(resolved, STAGES), build)


def point_hash(cfg: DictConfig, cache: PointCache) -> str:
    """A point's config hash as :func:`advirl.app.run_job` computes it, from its config and
    its world alone (each world built once per cache): a launcher's resume check before it
    hands out tasks. Raises what :func:`~advirl.stages.validate` or the world's builder raises."""
    resolved = validate(cfg)
    key = config_key(resolved, ("env",))
    if key not in cache.worlds:
        cache.worlds[key] = build_world(cfg).fingerprint()
    return tracking.config_hash(resolved, cache.worlds[key], code_of(resolved))


def compute(
    cfg: DictConfig,
    resolved: dict[str, Any],
    stages: Stages,
    launch_dir: Path,
    cache: PointCache,
    block: tuple[tuple[int | None, float], ...] = (),
) -> tuple[PointResult, bool]:
    """Run the point on the built stages; the δ-free part and the clean references come
    from ``cache``, or from the disk cache when enabled, if they were computed before. The
    first point of a ``block`` computes the δ-free part of each of the block's seeds and
    fits the learner for all its points in one batch (its ``time_point`` carries both).
    Returns the point and whether its δ-free part was cached."""
    # Lazy: the stages' numerical code, not needed to validate a config or hash a point.
    from advirl.cache import cached
    from advirl.experiment import clean_return, demonstrations, prefitted, run_point, victim_of

    def on_disk(function: Callable) -> Any:
        return cached(function, launch_dir / cfg.cache.dir) if cfg.cache.enabled else function

    aimed = stages.attacker.depends_on_delta  # its attack is one δ's, for one learner and deployment

    def demos_at(seed: int, delta: float) -> tuple[Demonstrations, bool]:
        """The δ-free part at ``seed`` (all else this point's; with an attacker that
        depends on δ, the part at ``delta``), and whether it was cached."""
        victim = victim_of(stages.attacker, delta, stages.learner, stages.evaluator)
        args = (stages.mdp, stages.attacker, cfg.epsilon, cfg.n_demos, seed, cfg.expert.alpha, victim)
        key = config_key(resolved | {"seed": seed, "delta": delta}, DEMOS_KEYS + (AIMED_KEYS if aimed else ()))
        hit = key in cache.demos

        def load() -> Demonstrations:
            nonlocal hit
            function = on_disk(demonstrations)
            if cfg.cache.enabled:
                hit = bool(function.check_call_in_cache(*args))
            return cast("Demonstrations", function(*args))

        return cache.demos.get(key, load), hit

    demos, cache_hit = demos_at(cfg.seed, cfg.delta)

    def clean(defence: Defence) -> float:
        reference = (stages.mdp, stages.learner, stages.evaluator, demos.expert, cfg.seed, defence)
        key = config_key(resolved, CLEAN_KEYS) + repr(defence)
        return cache.clean.get(key, lambda: on_disk(clean_return)(*reference))

    learner = stages.learner
    if block:
        points = tuple((cfg.seed if seed is None else seed, delta) for seed, delta in block)
        cache.demos.reserve(len(set(points) if aimed else {seed for seed, _ in points}) + 1)
        keys = (*DEMOS_KEYS, "learner", "defence", *(("evaluator",) if aimed else ()))
        shared = tuple(k for k in keys if k != "seed")
        learner = cache.prefitted.get(
            config_key(resolved, shared) + repr(points),
            lambda: prefitted(
                stages.mdp,
                stages.learner,
                stages.defence,
                [(demos_at(seed, delta)[0], delta, seed) for seed, delta in points],
            ),
        )
    point = run_point(
        stages.mdp,
        stages.attacker,
        learner,
        stages.evaluator,
        delta=cfg.delta,
        epsilon=cfg.epsilon,
        n_demos=cfg.n_demos,
        seed=cfg.seed,
        expert_alpha=cfg.expert.alpha,
        defence=stages.defence,
        demos=demos,
        clean_return=clean,
    )
    return point, cache_hit
