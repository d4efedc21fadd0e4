"""The Hydra app: one experiment point per job, tracked as one MLflow run.

``python -m advirl [overrides]`` runs one point; ``--multirun`` sweeps, each job a child
run of the sweep's parent run. The default launcher (``hydra/launcher=advirl``,
:mod:`hydra_plugins.advirl_launcher`) hands whole blocks of points that share their
δ-free part to each worker, which calls :func:`run_job` for each; ``hydra/launcher=joblib``
still works, one point a job. A job that raises is recorded as a FAILED run with the error
as a tag; in a multirun the other jobs go on, in a single run the process exits non-zero
with a one-line message (``HYDRA_FULL_ERROR=1`` shows the traceback).

Order of work in a job, cheapest first, so that a bad value costs as little as possible
and never leaves a run behind:

1. range checks of the top-level values, then of the ``_target_`` names (:mod:`advirl.targets`);
2. the stages are built from the config (their constructors validate their settings);
3. the point's config hash (config, world content, code), and the resume check;
4. the point is computed, its δ-free part (expert data and attack) shared in memory with
   the other points of the same block, and on disk through ``joblib.Memory``;
5. its MLflow run is written: created with the point's start time, then params,
   metrics and tags in one batch, the artifacts in one upload, and closed FINISHED (or
   FAILED, with the error in the ``error`` tag). MLflow is imported only here.
"""

from __future__ import annotations

import functools
import json
import logging
import os
import resource
import shutil
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import hydra
import yaml
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import advirl.config  # noqa: F401  (registers the schemas)
from advirl import tracking
from advirl.cancel import critical_section
from advirl.checks import check_point
from advirl.errors import AdvirlError, ConfigError, RunNotWrittenError
from advirl.memo import BoundedCache
from advirl.processes import age_seconds
from advirl.provenance import code_fingerprint, code_version, packages_fingerprint
from advirl.run_store import RunRecord, RunWriter
from advirl.sweep import JobRecord, SweepDir, SweepState
from advirl.targets import check_targets

if TYPE_CHECKING:
    from advirl.attackers import Attacker
    from advirl.defences import Defence
    from advirl.evaluation import Evaluator
    from advirl.experiment import Demonstrations, PointResult
    from advirl.learners import Learner
    from advirl.mdp import TabularMDP

log = logging.getLogger(__name__)

#: Errors whose message is the whole story for the user: printed as one line.
USER_ERRORS = (AdvirlError, ValueError, InstantiationException)
#: The config tree, inside the package: in a checkout ``advirl/conf`` links to the top-level
#: conf/, and the wheel carries its files there (pyproject.toml), so ``python -m advirl``
#: finds them from any folder.
CONF_DIR = str(Path(__file__).resolve().parent / "conf")
#: Config groups whose members are stages of a point, in the order they are built.
STAGES = ("env", "learner", "evaluator", "defence", "attacker")
#: What ``figures`` accepts; ``true`` is read as ``full``.
FIGURES = ("full", "compact", "false")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    return run(cfg)


@dataclass(frozen=True)
class JobContext:
    """What a job needs from Hydra's runtime, passed explicitly so a launcher can run many
    jobs in one process without rebuilding Hydra's per-job state.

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

    @staticmethod
    def from_hydra() -> JobContext:
        hc = HydraConfig.get()
        multirun = hc.mode == RunMode.MULTIRUN
        launch_dir = Path(hc.runtime.cwd)
        return JobContext(
            multirun=multirun,
            launch_dir=launch_dir,
            sweep=SweepDir(launch_dir / hc.sweep.dir).parent() if multirun else None,
            job_num=int(OmegaConf.select(cast(DictConfig, hc), "job.num", default=0) or 0),
            choices=dict(hc.runtime.choices),
        )


@dataclass(frozen=True)
class JobOutcome:
    """How a job ended: ``finished``, ``failed``, ``skipped`` or ``lost``, its run, value and error."""

    outcome: str
    run_id: str | None = None
    value: float | None = None
    error: str | None = None

    def record(self, num: int) -> JobRecord:
        return JobRecord(num, self.outcome, self.run_id, self.error)


def run(cfg: DictConfig) -> float | None:
    """Hydra's task function: run and track one point; returns ``return_deployed``
    (``None`` if skipped or failed in a sweep). Under Hydra's own launchers each job
    records its outcome in the sweep dir itself: they run on the launching host."""
    ctx = JobContext.from_hydra()
    outcome = run_job(cfg, ctx)
    if ctx.multirun:
        SweepDir(ctx.launch_dir / HydraConfig.get().sweep.dir).record([outcome.record(ctx.job_num)])
    return outcome.value


def run_job(cfg: DictConfig, ctx: JobContext, batch: RunBatch | None = None) -> JobOutcome:
    """Run and track one point of a sweep or a single run (see the module docstring). Its run
    is in the store when this returns, or, with ``batch`` and a SQLite store, in ``batch``
    for the task to write (:class:`RunBatch`). Outcomes go back to the caller, which records them.
    """
    parent = ctx.sweep
    run_id: str | None = None
    try:
        resolved = validate(cfg)
        uri = tracking.resolve_uri(cfg.tracking.uri, ctx.launch_dir, create=True)
        if parent is None:  # a sweep's callback has checked the server already
            tracking.check_reachable(uri, cfg.tracking.timeout)
        stages, world = _built(cfg, resolved)
        chash = tracking.config_hash(resolved, world, code_of(resolved))
        if parent and cfg.tracking.skip_finished:
            done = parent.finished.get(chash)
            if done is not None:
                log.debug("skipped: run %s already FINISHED with config hash %s", done, chash)
                return JobOutcome("skipped", done)
        point, record, failure = point_record(cfg, resolved, stages, uri, parent, chash, ctx)
        if batch is not None and run_writer(uri).direct:
            batch.add(ctx.job_num, uri, record)
        else:
            try:
                write_runs(uri, [record])
            except Exception as err:
                raise RunNotWrittenError(not_written(uri, err)) from err
        run_id = record.run_id  # the client path assigns it as it writes
        if failure is not None:
            raise failure
        assert point is not None
        if not ctx.multirun or cfg.verbose:
            print(summary(cfg, point, run_id, uri))
        return JobOutcome("finished", run_id, float(point.metrics["return_deployed"]))
    except Exception as err:
        message = one_line(err)
        if os.environ.get("HYDRA_FULL_ERROR") == "1" or not (ctx.multirun or isinstance(err, USER_ERRORS)):
            raise
        if not ctx.multirun:
            print(f"advirl: error: {message}", file=sys.stderr)
            print("advirl: set HYDRA_FULL_ERROR=1 for the traceback", file=sys.stderr)
            raise SystemExit(1) from None
        if cfg.get("verbose", False):
            print(f"advirl: error in job {ctx.job_num}: {message}", file=sys.stderr)
        return JobOutcome("failed", run_id, error=message)


#: One writer (MLflow client, database engine) per tracking URI and process.
run_writer = functools.cache(RunWriter)


def not_written(uri: str, err: BaseException) -> str:
    return f"its run could not be written to {uri}: {one_line(err)}"


#: A task writes its pending runs after any point that ends this many seconds after the
#: oldest of them, or that itself took this long.
FLUSH_S = 1.0


class RunBatch:
    """The runs of a task's finished points, waiting to be written to a SQLite store.

    A run costs one transaction of MLflow's tables, ~6 ms alone (an fsync-bound commit
    that touches some 180 index pages, whatever it holds) against ~1.5 ms in a block of
    runs (docs/performance.md, "Writing runs"). The task writes its batch at the end of each block of
    points (all δ of one seed, whose fits ran together), and after any point that ends
    :data:`FLUSH_S` or more after the oldest run in the batch, or that itself took that long
    (:meth:`due`). So a worker that dies loses the point it was computing and, of its block,
    at most the points that finished in the second before that point began; where points
    take a second or more, each run is written as its point ends.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[int, str, RunRecord]] = []
        self._oldest = 0.0

    def add(self, num: int, uri: str, record: RunRecord) -> None:
        if not self._pending:
            self._oldest = time.monotonic()
        self._pending.append((num, uri, record))

    def due(self, point_seconds: float) -> bool:
        """Whether to write now, after a point that took ``point_seconds``."""
        if not self._pending:
            return False
        return point_seconds >= FLUSH_S or time.monotonic() - self._oldest >= FLUSH_S

    def flush(self, failed: Callable[[int, str], None]) -> None:
        """Write the runs, one transaction a store, as one critical section (a cancel waits
        for it); ``failed(job number, error)`` for each job whose run could not be written."""
        with critical_section():
            for uri in dict.fromkeys(uri for _, uri, _ in self._pending):
                jobs = [(num, record) for num, at, record in self._pending if at == uri]
                try:
                    write_runs(uri, [record for _, record in jobs])
                except Exception as err:
                    for num, _ in jobs:
                        failed(num, not_written(uri, err))
            self._pending = []


def write_runs(uri: str, records: list[RunRecord]) -> None:
    """Write the records to the store at ``uri``, then delete their artifact folders."""
    try:
        with critical_section():  # a cancelled task finishes the write it started
            run_writer(uri).write(records)
    finally:
        for record in records:
            if record.artifacts is not None:
                shutil.rmtree(record.artifacts, ignore_errors=True)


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
    resolved = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))
    missing = sorted(missing_keys(resolved))
    if missing:
        raise ConfigError(f"{', '.join(missing)}: no value given; set it on the command line, e.g. {missing[0]}=...")
    check_point(cfg.delta, cfg.epsilon, cfg.n_demos, cfg.expert.alpha, cfg.seed)
    figure_mode(cfg.figures, multirun=False)
    check_targets(resolved, bool(cfg.trusted_targets), resolved.get("trusted_packages") or ())
    return resolved


def missing_keys(tree: Any, path: str = "") -> list[str]:
    """The keys left ``???`` in a resolved config, as ``OmegaConf.missing_keys`` names them
    (a walk over plain containers: that function costs 3 ms a job on the config itself)."""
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


# The δ-free part of the last points this process computed: a block of points that share
# it (all δ of one world, seed, ε, attacker, N, α) builds the stages and the attack once,
# and the clean references of its defence (δ = 0 with and without it) once.
_STAGES = BoundedCache(2)
_DEMOS = BoundedCache(2)  # grown to the seeds of a task, and one more (compute)
_CLEAN = BoundedCache(8)
_PREFITTED = BoundedCache(1)  # the current task's fits
#: What the δ-free part (:func:`advirl.experiment.demonstrations`) depends on.
DEMOS_KEYS = ("env", "attacker", "epsilon", "n_demos", "seed", "expert")
#: What it also depends on with an attacker that aims at the learner (a :class:`~advirl.attackers.base.Victim`).
AIMED_KEYS = ("delta", "learner", "evaluator")
#: What a clean reference (:func:`advirl.experiment.clean_return`) depends on, with its defence.
CLEAN_KEYS = ("env", "learner", "evaluator", "n_demos", "seed", "expert")


def _key(resolved: dict[str, Any], keys: tuple[str, ...]) -> str:
    return json.dumps({k: resolved.get(k) for k in keys}, sort_keys=True, default=str)


def code_of(resolved: dict[str, Any]) -> str:
    """What code computes a point: advirl's, and that of the packages its config trusts."""
    return code_fingerprint() + packages_fingerprint(tuple(resolved.get("trusted_packages") or ()))


_WORLDS: dict[str, str] = {}  # env config → world fingerprint, for point_hash


def point_hash(cfg: DictConfig) -> str:
    """A point's config hash as :func:`run_job` computes it, from its config and its world
    alone (each world built once per process): a launcher's resume check before it
    hands out tasks. Raises what :func:`validate` or the world's builder raises."""
    resolved = validate(cfg)
    key = _key(resolved, ("env",))
    if key not in _WORLDS:
        _WORLDS[key] = build_world(cfg).fingerprint()
    return tracking.config_hash(resolved, _WORLDS[key], code_of(resolved))


def _built(cfg: DictConfig, resolved: dict[str, Any]) -> tuple[Stages, str]:
    """The stages and the world's fingerprint, shared by the points of one block."""

    def build() -> tuple[Stages, str]:
        stages = build_stages(cfg)
        return stages, stages.mdp.fingerprint()

    return _STAGES.get(_key(resolved, STAGES), build)


def point_record(
    cfg: DictConfig,
    resolved: dict[str, Any],
    stages: Stages,
    uri: str,
    parent: SweepState | None,
    chash: str,
    ctx: JobContext,
) -> tuple[PointResult | None, RunRecord, Exception | None]:
    """Compute one point and the run that records it, for the caller to write. The run is
    FAILED, with an ``error`` tag, if the point, its figures or its detection raise; the
    error is handed back, not raised. MLflow is imported only after the point is computed."""
    started_ms = int(time.time() * 1000)
    failure: Exception | None = None
    timing: dict[str, float] = {}
    found: tuple[dict[str, float], dict[str, str]] = ({}, {})
    point: PointResult | None = None
    if not ctx.multirun and (age := age_seconds()) is not None:
        timing["time_startup"] = age
    artifacts = Path(tempfile.mkdtemp(prefix="advirl-"))
    try:  # the artifact folder goes with the record, or is deleted here
        try:
            start = time.perf_counter()
            point, cache_hit = compute(cfg, resolved, stages, ctx.launch_dir, ctx.block)
            timing |= {"time_point": time.perf_counter() - start, "cache_hit": float(cache_hit)}
            mode = figure_mode(cfg.figures, ctx.multirun)
            if mode != "false" and point.mdp.grid is not None:
                start = time.perf_counter()
                write_figures(point, artifacts, full=mode == "full")
                timing["time_figures"] = time.perf_counter() - start
            if cfg.detect is not None:
                found = detection(cfg, point, artifacts)
        except Exception as err:  # recorded in the run
            failure = err
        # The plain resolved config through libyaml's safe dumper, where PyYAML has it (1 ms;
        # the pure-Python one takes 4 ms, and OmegaConf.to_yaml 23 ms, rebuilding a DictConfig).
        dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
        config_yaml = yaml.dump(resolved, Dumper=dumper, sort_keys=False, allow_unicode=True)
        Path(artifacts, "config.yaml").write_text(config_yaml)
        timing["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

        if parent:
            experiment = parent.experiment_id
        else:
            experiment = tracking.experiment_id(run_writer(uri).client, cfg.tracking.experiment, uri)
        tags = {
            "config_hash": chash, "code_version": code_version(), "code_fingerprint": code_fingerprint(),
            "hydra_job_num": str(ctx.job_num), "env": stages.mdp.name,
        }  # fmt: skip
        tags |= {group: str(ctx.choices.get(group)) for group in ("attacker", "learner", "evaluator", "defence")}
        if parent:
            tags["mlflow.parentRunId"] = parent.run_id
        defence = "" if tags["defence"] in ("none", "None") else f"-{tags['defence']}"
        name = f"{tags['env']}-{tags['attacker']}{defence}-d{cfg.delta}-e{cfg.epsilon}-s{cfg.seed}"
        if failure is not None:
            tags["error"] = one_line(failure)
        # A point that computed keeps its metrics even if its figures then failed.
        metrics = point.metrics | timing | found[0] if point is not None else {}
        if point is not None:
            tags |= {"attack_status": point.demos.attack.status, "learner_converged": str(point.learned.converged)}
        tags |= found[1]
        status = "FAILED" if failure else "FINISHED"
        params = tracking.flatten(resolved)
        record = RunRecord(
            experiment, name, started_ms, int(time.time() * 1000), status, tags, params, metrics, artifacts
        )
    except BaseException:
        shutil.rmtree(artifacts, ignore_errors=True)
        raise
    return point, record, failure


def compute(
    cfg: DictConfig, resolved: dict[str, Any], stages: Stages, launch_dir: Path,
    block: tuple[tuple[int | None, float], ...] = (),
) -> tuple[PointResult, bool]:  # fmt: skip
    """Run the point on the built stages; the δ-free part and the clean references come
    from memory, or from the disk cache when enabled, if they were computed before. The
    first point of a ``block`` computes the δ-free part of each of the block's seeds and
    fits the learner for all its points in one batch (its ``time_point`` carries both)."""
    from advirl.experiment import clean_return, demonstrations, prefitted, run_point, victim_of

    def on_disk(function: Any) -> Any:
        if not cfg.cache.enabled:
            return function
        from advirl.cache import cached

        return cached(function, launch_dir / cfg.cache.dir)

    aimed = stages.attacker.depends_on_delta  # its attack is one δ's, for one learner and deployment

    def demos_at(seed: int, delta: float) -> tuple[Demonstrations, bool]:
        """The δ-free part at ``seed`` (all else this point's; with an attacker that
        depends on δ, the part at ``delta``), and whether it was cached."""
        victim = victim_of(stages.attacker, delta, stages.learner, stages.evaluator)
        args = (stages.mdp, stages.attacker, cfg.epsilon, cfg.n_demos, seed, cfg.expert.alpha, victim)
        key = _key(resolved | {"seed": seed, "delta": delta}, DEMOS_KEYS + (AIMED_KEYS if aimed else ()))
        hit = key in _DEMOS

        def load() -> Demonstrations:
            nonlocal hit
            function = on_disk(demonstrations)
            if cfg.cache.enabled:
                hit = bool(function.check_call_in_cache(*args))
            return cast("Demonstrations", function(*args))

        return _DEMOS.get(key, load), hit

    demos, cache_hit = demos_at(cfg.seed, cfg.delta)

    def clean(defence: Defence) -> float:
        reference = (stages.mdp, stages.learner, stages.evaluator, demos.expert, cfg.seed, defence)
        return _CLEAN.get(_key(resolved, CLEAN_KEYS) + repr(defence), lambda: on_disk(clean_return)(*reference))

    learner = stages.learner
    if block:
        points = tuple((cfg.seed if seed is None else seed, delta) for seed, delta in block)
        _DEMOS.reserve(len(set(points) if aimed else {seed for seed, _ in points}) + 1)
        keys = (*DEMOS_KEYS, "learner", "defence", *(("evaluator",) if aimed else ()))
        shared = tuple(k for k in keys if k != "seed")
        learner = _PREFITTED.get(
            _key(resolved, shared) + repr(points),
            lambda: prefitted(
                stages.mdp, stages.learner, stages.defence,
                [(demos_at(seed, delta)[0], delta, seed) for seed, delta in points],
            ),
        )  # fmt: skip
    point = run_point(
        stages.mdp, stages.attacker, learner, stages.evaluator, delta=cfg.delta, epsilon=cfg.epsilon,
        n_demos=cfg.n_demos, seed=cfg.seed, expert_alpha=cfg.expert.alpha, defence=stages.defence, demos=demos,
        clean_return=clean,
    )  # fmt: skip
    return point, cache_hit


def write_figures(point: PointResult, folder: Path, full: bool) -> None:
    """``figures/compact.png`` and ``figures/point.npz`` always, ``figures/point.png`` when ``full``."""
    from advirl.snapshot import PointArrays, compact_picture

    arrays = PointArrays.of(point)
    (folder / "figures").mkdir()
    arrays.save(folder / "figures" / "point.npz")
    # A palette PNG at zlib level 1: Four Rooms' in ~2 ms and ~15 kB (docs/guide/tracking.md).
    compact_picture(arrays).save(folder / "figures" / "compact.png", compress_level=1)
    if full:
        import matplotlib.pyplot as plt

        from advirl.plots import point_figure

        fig = point_figure(arrays)
        fig.savefig(folder / "figures" / "point.png", dpi=100)
        plt.close(fig)


def detection(cfg: DictConfig, point: PointResult, folder: Path) -> tuple[dict[str, float], dict[str, str]]:
    """Score the point's mixed demonstrations with each detector: AUROC and TPR at 5% FPR
    as metrics (and ``figures/detection.png`` in ``folder``), or a tag saying why not."""
    import matplotlib.pyplot as plt

    from advirl.detection.run import detect_point  # the advirl[detect] extra
    from advirl.detection.settings import VAEConfig

    if not 0 < point.is_adversarial.mean() < 1:  # e.g. the delta=0 points of a sweep
        return {}, {"detection": "skipped: needs 0 < delta < 1"}
    vae = VAEConfig(**OmegaConf.to_container(cfg.detect.vae))  # type: ignore[arg-type]
    found, figure = detect_point(
        point, list(cfg.detect.detectors), vae, figures=figure_mode(cfg.figures, False) != "false"
    )
    if figure is not None:
        (folder / "figures").mkdir(exist_ok=True)
        figure.savefig(folder / "figures" / "detection.png")
        plt.close(figure)
    return found, {}


def one_line(err: BaseException) -> str:
    """The innermost message of an error, on one line."""
    while isinstance(err, InstantiationException) and err.__cause__ is not None:
        err = err.__cause__
    return " ".join(str(err).split()) or type(err).__name__


def summary(cfg: DictConfig, point: PointResult, run_id: str, uri: str) -> str:
    m, attack, learned = point.metrics, point.demos.attack, point.learned
    if uri.startswith(("http://", "https://")):
        view = f"open {uri} (the tracking server's UI)"
    else:
        ui = uri if not uri.startswith(tracking.SQLITE) else cfg.tracking.uri
        view = f"mlflow ui --backend-store-uri {ui} --host 127.0.0.1"
    return "\n".join(
        [
            f"advirl: {attack.attacker} attack, delta={cfg.delta} epsilon={cfg.epsilon} seed={cfg.seed}",
            f"  return_deployed   {m['return_deployed']:9.3f}   (optimal {m['return_optimal']:.3f}, "
            f"expert {m['return_expert']:.3f}, uniform {m['return_uniform']:.3f})",
            f"  return_relearned  {m['return_relearned']:9.3f}   (Theorem 1 prediction {m['theorem1_prediction']:.3f})",
            f"  adversary         {m['return_adversary']:9.3f}   (status {attack.status}, distance "
            f"{attack.distance:.4f} <= epsilon {attack.epsilon:g}, {attack.solve_time:.2f} s)",
            f"  learner           {'converged' if learned.converged else 'NOT converged'} in "
            f"{learned.iterations} iterations, gap {learned.gap:.2e}, {learned.seconds:.2f} s",
            f"  MLflow run {run_id} in experiment '{cfg.tracking.experiment}' at {uri}",
            f"  view: {view}",
        ]
    )
