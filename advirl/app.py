"""The Hydra app: one experiment point per job, tracked as one MLflow run.

``python -m advirl [overrides]`` runs one point; ``--multirun`` sweeps, each job a child
run of the sweep's parent run. The default launcher (``hydra/launcher=advirl``) hands whole
blocks of points that share their δ-free part to each worker (:mod:`advirl.tasks`), which
calls :func:`run_job` for each; ``hydra/launcher=joblib`` still works, one point a job
(:func:`run`). A job that raises is recorded as a FAILED run with the error as a tag; in a
multirun the other jobs go on, in a single run the process exits non-zero with a one-line
message (``HYDRA_FULL_ERROR=1`` shows the traceback).

Order of work in a job, cheapest first, so that a bad value costs as little as possible
and never leaves a run behind:

1. range checks of the top-level values, then of the ``_target_`` names (:mod:`advirl.stages`);
2. the stages are built from the config (their constructors validate their settings);
3. the point's config hash (config, world content, code), and the resume check;
4. the point is computed, its δ-free part shared in memory with the other points of the
   same block (:mod:`advirl.points`), and on disk through ``joblib.Memory``;
5. its MLflow run is written (:mod:`advirl.records`).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import cast

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

import advirl.config  # noqa: F401  (registers the schemas)
from advirl import tracking
from advirl.errors import AdvirlError, ConfigError, RunNotWrittenError, StoreUnreachableError, one_line
from advirl.points import JobContext, PointCache
from advirl.records import RunBatch, not_written, point_record, summary, write_runs
from advirl.stages import code_of, validate
from advirl.sweep import JobOutcome, SweepDir
from advirl.targets import TRUST, check_config_code

#: Errors whose message is the whole story for the user: printed as one line.
USER_ERRORS = (AdvirlError, ValueError, InstantiationException)
#: The config tree, inside the package: in a checkout ``advirl/conf`` links to the top-level
#: conf/, and the wheel carries its files there (pyproject.toml), so ``python -m advirl``
#: finds them from any folder.
CONF_DIR = str(Path(__file__).resolve().parent / "conf")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    return run(cfg)


def refuse_config_code(config: DictConfig) -> None:
    """:func:`advirl.targets.check_config_code`, its refusal said in one line (exit status 1)."""
    try:
        check_config_code(config)
    except ConfigError as err:
        print(f"advirl: error: {err}", file=sys.stderr)
        raise SystemExit(1) from None


def hydra_context() -> JobContext:
    """The context of the job Hydra is running, from its runtime config."""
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


def run(cfg: DictConfig) -> float | None:
    """Hydra's task function: run and track one point; returns ``return_deployed``
    (``None`` if skipped or failed in a sweep). Under Hydra's own launchers each job
    records its outcome in the sweep dir itself: they run on the launching host. Each job
    has a cache of its own, so its δ-free part comes from the disk cache, if enabled."""
    # What advirl.__main__ checks before Hydra instantiates the config's callbacks, again for a
    # process that did not start there (Hydra's own launchers' jobs, a notebook's hydra.main).
    parts = {key: cfg.get(key) for key in TRUST} | {"hydra": HydraConfig.get()}
    refuse_config_code(OmegaConf.create(parts))
    ctx = hydra_context()
    outcome = run_job(cfg, ctx, PointCache())
    if ctx.multirun:
        SweepDir(ctx.launch_dir / HydraConfig.get().sweep.dir).record([outcome])
    return outcome.value


def run_job(cfg: DictConfig, ctx: JobContext, cache: PointCache, batch: RunBatch | None = None) -> JobOutcome:
    """Run and track one point of a sweep or a single run (see the module docstring), with
    what ``cache`` holds. Its run is in the store when this returns, or, with ``batch`` and a
    SQLite store, in ``batch`` for the task to write. Outcomes go back to the caller, which
    records them."""
    parent = ctx.sweep
    run_id: str | None = None
    try:
        resolved = validate(cfg)
        uri = tracking.resolve_uri(cfg.tracking.uri, ctx.launch_dir, create=True)
        if parent is None:  # a sweep's callback has checked the server already
            tracking.check_reachable(uri, cfg.tracking.timeout)
        stages, world = cache.built(cfg, resolved)
        chash = tracking.config_hash(resolved, world, code_of(resolved))
        if parent and cfg.tracking.skip_finished:
            done = parent.finished.get(chash)
            if done is not None:
                return JobOutcome(ctx.job_num, "skipped", done)
        point, record, failure = point_record(cfg, resolved, stages, uri, chash, ctx, cache)
        store = cache.store(uri, cfg.tracking.outage)
        if batch is not None and store.direct:
            batch.add(ctx.job_num, store, record)
        else:
            try:
                write_runs(store, [record])
            except StoreUnreachableError as err:  # lost, not failed: a re-run runs it
                return JobOutcome(ctx.job_num, "lost", error=f"lost: {one_line(err)}")
            except Exception as err:
                raise RunNotWrittenError(not_written(uri, err)) from err
        run_id = record.run_id  # the client path assigns it as it writes
        if failure is not None:
            raise failure
        assert point is not None
        if not ctx.multirun or cfg.verbose:
            print(summary(cfg, point, run_id, uri, record.experiment_id))
        return JobOutcome(ctx.job_num, "finished", run_id, value=float(point.metrics["return_deployed"]))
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
        return JobOutcome(ctx.job_num, "failed", run_id, error=message)
