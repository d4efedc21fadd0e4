"""What a point leaves behind: its MLflow run (params, metrics, tags, artifacts), its figures,
its detection scores, and the one-screen summary of a single run.

A point's run is written once, complete, after the point is computed (:func:`point_record`
builds it): created with the point's start time, then params, metrics and tags in one
batch, the artifacts in one upload, and closed FINISHED (or FAILED, with the error in the
``error`` tag). A sweep's task writes its runs in batches (:class:`RunBatch`).
"""

from __future__ import annotations

import resource
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml
from omegaconf import DictConfig, OmegaConf

from advirl import tracking
from advirl.cancel import critical_section
from advirl.errors import one_line
from advirl.points import JobContext, PointCache, compute
from advirl.processes import age_seconds
from advirl.provenance import code_fingerprint, code_version
from advirl.run_store import RunRecord, RunStore
from advirl.stages import Stages, figure_mode

if TYPE_CHECKING:
    from advirl.experiment import PointResult

#: A task writes its pending runs after any point that ends this many seconds after the
#: oldest of them, or that itself took this long.
FLUSH_S = 1.0


def not_written(uri: str, err: BaseException) -> str:
    return f"its run could not be written to {uri}: {one_line(err)}"


def write_runs(store: RunStore, records: list[RunRecord]) -> None:
    """Write the records to ``store``, then delete their artifact folders."""
    try:
        with critical_section():  # a cancelled task finishes the write it started
            store.write(records)
    finally:
        for record in records:
            if record.artifacts is not None:
                shutil.rmtree(record.artifacts, ignore_errors=True)


class RunBatch:
    """The runs of a task's finished points, waiting to be written to a SQLite store.

    A run costs one transaction of MLflow's tables, fsync-bound whatever it holds, and a
    block of runs shares one (docs/performance.md, "Writing runs"). The task writes its
    batch at the end of each block of points (all δ of one seed, whose fits ran together),
    and after any point that ends :data:`FLUSH_S` or more after the oldest run in the batch,
    or that itself took that long (:meth:`due`). So a worker that dies loses the point it
    was computing and, of its block, at most the points that finished in the second before
    that point began; where points take a second or more, each run is written as its point ends.
    """

    def __init__(self) -> None:
        self._pending: list[tuple[int, RunStore, RunRecord]] = []
        self._oldest = 0.0

    def add(self, num: int, store: RunStore, record: RunRecord) -> None:
        if not self._pending:
            self._oldest = time.monotonic()
        self._pending.append((num, store, record))

    def due(self, point_seconds: float) -> bool:
        """Whether to write now, after a point that took ``point_seconds``."""
        if not self._pending:
            return False
        return point_seconds >= FLUSH_S or time.monotonic() - self._oldest >= FLUSH_S

    def flush(self, failed: Callable[[int, str], None]) -> None:
        """Write the runs, one transaction a store, as one critical section (a cancel waits
        for it); ``failed(job number, error)`` for each job whose run could not be written."""
        with critical_section():
            for store in dict.fromkeys(store for _, store, _ in self._pending):
                jobs = [(num, record) for num, at, record in self._pending if at is store]
                try:
                    write_runs(store, [record for _, record in jobs])
                except Exception as err:
                    for num, _ in jobs:
                        failed(num, not_written(store.uri, err))
            self._pending = []


def point_record(
    cfg: DictConfig,
    resolved: dict[str, Any],
    stages: Stages,
    uri: str,
    chash: str,
    ctx: JobContext,
    cache: PointCache,
) -> tuple[PointResult | None, RunRecord, Exception | None]:
    """Compute one point and the run that records it, for the caller to write. The run is
    FAILED, with an ``error`` tag, if the point, its figures or its detection raise; the
    error is handed back, not raised. MLflow is imported only after the point is computed."""
    parent = ctx.sweep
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
            point, cache_hit = compute(cfg, resolved, stages, ctx.launch_dir, cache, ctx.block)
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
        # The plain resolved config through libyaml's safe dumper, where PyYAML has it: the
        # pure-Python one is 4× slower, and OmegaConf.to_yaml rebuilds a DictConfig.
        dumper = getattr(yaml, "CSafeDumper", yaml.SafeDumper)
        config_yaml = yaml.dump(resolved, Dumper=dumper, sort_keys=False, allow_unicode=True)
        Path(artifacts, "config.yaml").write_text(config_yaml)
        timing["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

        store = cache.store(uri, cfg.tracking.outage)
        experiment = parent.experiment_id if parent else store.experiment_id(cfg.tracking.experiment)
        tags = {
            "config_hash": chash,
            "code_version": code_version(),
            "code_fingerprint": code_fingerprint(),
            "hydra_job_num": str(ctx.job_num),
            "env": stages.mdp.name,
        }
        tags |= {group: str(ctx.choices.get(group)) for group in ("attacker", "learner", "evaluator", "defence")}
        if parent:
            tags["mlflow.parentRunId"] = parent.run_id
        defence = "" if tags["defence"] in ("none", "None") else f"-{tags['defence']}"
        learner = "" if tags["learner"] in ("maxent", "None") else f"-{tags['learner']}"
        name = f"{tags['env']}-{tags['attacker']}{defence}{learner}-d{cfg.delta}-e{cfg.epsilon}-s{cfg.seed}"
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


def write_figures(point: PointResult, folder: Path, full: bool) -> None:
    """``figures/compact.png`` and ``figures/point.npz`` always, ``figures/point.png`` when ``full``."""
    # Lazy: numpy and Pillow (and matplotlib for the full figure) only for a point that draws.
    from advirl.snapshot import PointArrays, compact_picture

    arrays = PointArrays.of(point)
    (folder / "figures").mkdir()
    arrays.save(folder / "figures" / "point.npz")
    # A palette PNG at zlib level 1: small and fast (docs/guide/tracking.md).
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

    from advirl.detection.run import detect_point  # the advirl[detect] extra: torch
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


def summary(cfg: DictConfig, point: PointResult, run_id: str, uri: str, experiment_id: str) -> str:
    """A single run's summary: its returns, the attack and the fit, and where its run is."""
    m, attack, learned = point.metrics, point.demos.attack, point.learned
    view = tracking.view_hint(uri, cfg.tracking.uri, experiment_id)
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
