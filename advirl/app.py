"""The Hydra app: one experiment point per job, tracked as one MLflow run.

``python -m advirl [overrides]`` runs one point; ``--multirun`` sweeps on the joblib
launcher, each job a child of the sweep's parent run. A job that raises is recorded as
a FAILED run with the error as a tag; in a multirun the other jobs go on, in a single
run the process exits non-zero with a one-line message (``HYDRA_FULL_ERROR=1`` shows
the traceback).
"""

from __future__ import annotations

import logging
import os
import resource
import sys
import time
from pathlib import Path
from typing import Any

import hydra
import joblib
import matplotlib.pyplot as plt
import mlflow
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from hydra.utils import instantiate
from mlflow.tracking import MlflowClient
from omegaconf import DictConfig, OmegaConf

import advirl.config  # noqa: F401  (registers the schemas)
from advirl import tracking
from advirl.detection.settings import VAEConfig
from advirl.errors import AdvirlError, ConfigError
from advirl.experiment import PointResult, check_point, demonstrations, run_point
from advirl.plots import point_figure
from advirl.sweep import SweepDir

log = logging.getLogger(__name__)

#: Errors whose message is the whole story for the user: printed as one line.
USER_ERRORS = (AdvirlError, ValueError, InstantiationException)
TRUSTED_PREFIX = "advirl."
#: The config tree at the top of the repository (the project is installed editable).
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    return run(cfg)


def run(cfg: DictConfig) -> float | None:
    """Run and track one point; returns ``return_deployed`` (``None`` if skipped or failed in a sweep)."""
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    launch_dir = Path(hc.runtime.cwd)
    sweep = SweepDir(launch_dir / hc.sweep.dir) if multirun else None
    job = int(OmegaConf.select(hc, "job.num", default=0) or 0)
    run_id: list[str] = []
    try:
        resolved = OmegaConf.to_container(cfg, resolve=True)
        check_targets(resolved, bool(cfg.trusted_targets))
        uri = tracking.resolve_uri(cfg.tracking.uri, launch_dir)
        parent = sweep.parent() if sweep else None
        if parent is None:  # a sweep's callback has checked the server already
            tracking.check_reachable(uri, cfg.tracking.timeout)
        client = MlflowClient(uri)
        mlflow.set_tracking_uri(uri)
        experiment = parent["experiment_id"] if parent else tracking.experiment_id(client, cfg.tracking.experiment, uri)
        chash = tracking.config_hash(resolved)
        if parent and cfg.tracking.skip_finished:
            done = parent["finished"].get(chash)
            if done is not None:
                sweep.record_job(job, "skipped", done)
                log.info("skipped: run %s already FINISHED with config hash %s", done, chash)
                return None
        point = tracked_point(cfg, resolved, client, experiment, parent, chash, job, launch_dir, run_id)
        if sweep:
            sweep.record_job(job, "finished", run_id[0])
        print(summary(cfg, point, run_id[0], uri))
        return point.metrics["return_deployed"]
    except Exception as err:
        message = one_line(err)
        if sweep:
            sweep.record_job(job, "failed", run_id[0] if run_id else None, message)
        if os.environ.get("HYDRA_FULL_ERROR") == "1" or not (multirun or isinstance(err, USER_ERRORS)):
            raise
        print(f"advirl: error: {message}", file=sys.stderr)
        if multirun:
            return None
        print("advirl: set HYDRA_FULL_ERROR=1 for the traceback", file=sys.stderr)
        raise SystemExit(1) from None


def tracked_point(cfg: DictConfig, resolved: dict[str, Any], client: MlflowClient, experiment: str,
                  parent: dict[str, str] | None, chash: str, job: int, launch_dir: Path,
                  run_id: list[str]) -> PointResult:
    """Compute one point inside an MLflow run; the run ends FAILED, with an ``error`` tag, if it raises."""
    choices = HydraConfig.get().runtime.choices
    tags = {"config_hash": chash, "git_commit": tracking.git_commit(launch_dir), "hydra_job_num": str(job)}
    tags |= {group: str(choices.get(group)) for group in ("env", "attacker", "learner", "evaluator")}
    if parent:
        tags["mlflow.parentRunId"] = parent["run_id"]
    name = f"{tags['env']}-{tags['attacker']}-d{cfg.delta}-e{cfg.epsilon}-s{cfg.seed}"
    run = tracking.retry_locked(lambda: client.create_run(experiment, run_name=name, tags=tags))
    run_id.append(run.info.run_id)
    with mlflow.start_run(run_id=run.info.run_id):
        try:
            tracking.log_batch(client, run.info.run_id, params=tracking.flatten(resolved))
            mlflow.log_text(OmegaConf.to_yaml(resolved), "config.yaml")
            start = time.perf_counter()
            point, cache_hit = compute(cfg, launch_dir)
            timing = {"time_point": time.perf_counter() - start, "cache_hit": float(cache_hit)}
            start = time.perf_counter()
            tracking.log_batch(client, run.info.run_id, metrics=point.metrics, tags={
                "attack_status": point.demos.attack.status, "learner_converged": str(point.learned.converged)})
            timing["time_logging"] = time.perf_counter() - start
            if cfg.figures:
                start = time.perf_counter()
                log_figures(point)
                timing["time_figures"] = time.perf_counter() - start
            if cfg.detect is not None:
                start = time.perf_counter()
                log_detection(cfg, client, run.info.run_id, point)
                timing["time_detection"] = time.perf_counter() - start
            timing["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
            tracking.log_batch(client, run.info.run_id, metrics=timing)
        except BaseException as err:
            tracking.retry_locked(lambda: client.set_tag(run.info.run_id, "error", one_line(err)))
            raise
    return point


def compute(cfg: DictConfig, launch_dir: Path) -> tuple[PointResult, bool]:
    """Validate, build the stages from the config and run the point; the δ-free part is cached."""
    check_point(cfg.delta, cfg.epsilon, cfg.n_demos, cfg.expert.alpha)
    if "horizon" in cfg.env and not cfg.env.horizon >= 1:
        raise ConfigError(f"env.horizon={cfg.env.horizon}: the horizon must be >= 1")
    mdp = instantiate(cfg.env, _convert_="all")
    attacker = instantiate(cfg.attacker, _convert_="all")
    learner = instantiate(cfg.learner, _convert_="all")
    evaluator = instantiate(cfg.evaluator, _convert_="all")
    args = (mdp, attacker, cfg.epsilon, cfg.n_demos, cfg.seed, cfg.expert.alpha)
    cache_hit = False
    if cfg.cache.enabled:
        cached = joblib.Memory(launch_dir / cfg.cache.dir, verbose=0).cache(demonstrations)
        cache_hit = cached.check_call_in_cache(*args)
        demos = cached(*args)
    else:
        demos = demonstrations(*args)
    point = run_point(mdp, attacker, learner, evaluator, delta=cfg.delta, epsilon=cfg.epsilon,
                      n_demos=cfg.n_demos, seed=cfg.seed, expert_alpha=cfg.expert.alpha, demos=demos)
    return point, cache_hit


def log_figures(point: PointResult) -> None:
    if point.mdp.grid is None:
        return
    fig = point_figure(point.mdp, point.learned.reward, {
        "expert": point.demos.expert_policy, "adversary": point.demos.attack.policy,
        "deployed": point.deployed_policy}, point.learned.trace)
    mlflow.log_figure(fig, "figures/point.png")
    plt.close(fig)


def log_detection(cfg: DictConfig, client: MlflowClient, run_id: str, point: PointResult) -> None:
    """Score the point's mixed demonstrations with each detector; log AUROC and TPR at 5% FPR."""
    from advirl.detection.run import detect_point  # the advirl[detect] extra

    if not 0 < point.is_adversarial.mean() < 1:  # e.g. the delta=0 points of a sweep
        tracking.log_batch(client, run_id, tags={"detection": "skipped: needs 0 < delta < 1"})
        return
    vae = VAEConfig(**OmegaConf.to_container(cfg.detect.vae))
    found, figure = detect_point(point, list(cfg.detect.detectors), vae, figures=bool(cfg.figures))
    tracking.log_batch(client, run_id, metrics=found)
    if figure is not None:
        mlflow.log_figure(figure, "figures/detection.png")
        plt.close(figure)


def check_targets(tree: Any, trusted: bool, path: str = "") -> None:
    """Only the project's own classes may be instantiated, unless ``trusted_targets=true``."""
    if isinstance(tree, dict):
        target = tree.get("_target_")
        if isinstance(target, str) and not trusted and not target.startswith(TRUSTED_PREFIX):
            raise ConfigError(
                f"{path}_target_={target!r} is outside the advirl package; "
                "set trusted_targets=true if you trust this code"
            )
        for key, value in tree.items():
            check_targets(value, trusted, f"{path}{key}.")


def one_line(err: BaseException) -> str:
    """The innermost message of an error, on one line."""
    while isinstance(err, InstantiationException) and err.__cause__ is not None:
        err = err.__cause__
    return " ".join(str(err).split()) or type(err).__name__


def summary(cfg: DictConfig, point: PointResult, run_id: str, uri: str) -> str:
    m, attack, learned = point.metrics, point.demos.attack, point.learned
    ui = uri if not uri.startswith(tracking.SQLITE) else cfg.tracking.uri
    return "\n".join([
        f"advirl: {attack.attacker} attack, delta={cfg.delta} epsilon={cfg.epsilon} seed={cfg.seed}",
        f"  return_deployed   {m['return_deployed']:9.3f}   (optimal {m['return_optimal']:.3f}, "
        f"expert {m['return_expert']:.3f}, uniform {m['return_uniform']:.3f})",
        f"  return_relearned  {m['return_relearned']:9.3f}   (Theorem 1 prediction {m['theorem1_prediction']:.3f})",
        f"  adversary         {m['return_adversary']:9.3f}   (status {attack.status}, distance "
        f"{attack.distance:.4f} <= epsilon {attack.epsilon:g}, {attack.solve_time:.2f} s)",
        f"  learner           {'converged' if learned.converged else 'NOT converged'} in "
        f"{learned.iterations} iterations, gap {learned.gap:.2e}, {learned.seconds:.2f} s",
        f"  MLflow run {run_id} in experiment '{cfg.tracking.experiment}' at {uri}",
        f"  view: mlflow ui --backend-store-uri {ui} --host 127.0.0.1",
    ])
