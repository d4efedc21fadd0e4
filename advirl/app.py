"""The Hydra app: one experiment point per job, tracked as one MLflow run.

``python -m advirl [overrides]`` runs one point; ``--multirun`` sweeps on the joblib
launcher, each job a child of the sweep's parent run. A job that raises is recorded as
a FAILED run with the error as a tag; in a multirun the other jobs go on, in a single
run the process exits non-zero with a one-line message (``HYDRA_FULL_ERROR=1`` shows
the traceback).

Order of work in a job, cheapest first, so that a bad value costs as little as possible
and never leaves a run behind:

1. range checks of the top-level values and of the ``_target_`` names (pure Python);
2. the stages are built from the config (their constructors validate their settings);
3. the point's config hash (config, world content, code), and the resume check;
4. the point is computed;
5. its MLflow run is written: created with the point's start time, then params,
   metrics, tags and artifacts in few transactions, and closed FINISHED (or FAILED,
   with the error in the ``error`` tag). MLflow is imported only here.
"""

from __future__ import annotations

import logging
import os
import resource
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import InstantiationException
from hydra.types import RunMode
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

import advirl.config  # noqa: F401  (registers the schemas)
from advirl import tracking
from advirl.checks import check_point
from advirl.errors import AdvirlError, ConfigError
from advirl.provenance import code_fingerprint, code_version
from advirl.sweep import SweepDir

if TYPE_CHECKING:
    from mlflow.tracking import MlflowClient

    from advirl.attackers import Attacker
    from advirl.evaluation import Evaluator
    from advirl.experiment import PointResult
    from advirl.learners import MaxEntIRL
    from advirl.mdp import TabularMDP

log = logging.getLogger(__name__)

#: Errors whose message is the whole story for the user: printed as one line.
USER_ERRORS = (AdvirlError, ValueError, InstantiationException)
TRUSTED_PREFIX = "advirl."
#: The config tree at the top of the repository (the project is installed editable).
CONF_DIR = str(Path(__file__).resolve().parent.parent / "conf")
#: Config groups whose members are stages of a point, in the order they are built.
STAGES = ("env", "learner", "evaluator", "attacker")


@hydra.main(version_base="1.3", config_path=CONF_DIR, config_name="config")
def main(cfg: DictConfig) -> float | None:
    return run(cfg)


@dataclass(frozen=True)
class Stages:
    """The instantiated members of the stage groups."""

    mdp: TabularMDP
    learner: MaxEntIRL
    evaluator: Evaluator
    attacker: Attacker


def validate(cfg: DictConfig) -> dict[str, Any]:
    """Check what needs no import beyond Hydra: mandatory values, ``_target_`` names and the
    ranges of the top-level values. Returns the resolved config as plain containers."""
    missing = sorted(OmegaConf.missing_keys(cfg))
    if missing:
        raise ConfigError(f"{', '.join(missing)}: no value given; set it on the command line, e.g. {missing[0]}=...")
    resolved = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))
    check_targets(resolved, bool(cfg.trusted_targets))
    check_point(cfg.delta, cfg.epsilon, cfg.n_demos, cfg.expert.alpha, cfg.seed)
    return resolved


def build_stages(cfg: DictConfig) -> Stages:
    """Instantiate every stage; a bad setting raises before any work is done."""
    if "horizon" in cfg.env and not cfg.env.horizon >= 1:
        raise ConfigError(f"env.horizon={cfg.env.horizon}: the horizon must be >= 1")
    built = {group: instantiate(cfg[group], _convert_="all") for group in STAGES}
    return Stages(built["env"], built["learner"], built["evaluator"], built["attacker"])


def run(cfg: DictConfig) -> float | None:
    """Run and track one point; returns ``return_deployed`` (``None`` if skipped or failed in a sweep)."""
    hc = HydraConfig.get()
    multirun = hc.mode == RunMode.MULTIRUN
    launch_dir = Path(hc.runtime.cwd)
    sweep = SweepDir(launch_dir / hc.sweep.dir) if multirun else None
    job = int(OmegaConf.select(cast(DictConfig, hc), "job.num", default=0) or 0)
    run_id: list[str] = []
    try:
        resolved = validate(cfg)
        uri = tracking.resolve_uri(cfg.tracking.uri, launch_dir)
        parent = sweep.parent() if sweep else None
        if parent is None:  # a sweep's callback has checked the server already
            tracking.check_reachable(uri, cfg.tracking.timeout)
        stages = build_stages(cfg)
        chash = tracking.config_hash(resolved, stages.mdp.fingerprint(), code_fingerprint())
        if sweep and parent and cfg.tracking.skip_finished:
            done = parent["finished"].get(chash)
            if done is not None:
                sweep.record_job(job, "skipped", done)
                log.info("skipped: run %s already FINISHED with config hash %s", done, chash)
                return None
        point = tracked_point(cfg, resolved, stages, uri, parent, chash, job, launch_dir, run_id)
        if sweep:
            sweep.record_job(job, "finished", run_id[0])
        print(summary(cfg, point, run_id[0], uri))
        return float(point.metrics["return_deployed"])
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


def tracked_point(
    cfg: DictConfig,
    resolved: dict[str, Any],
    stages: Stages,
    uri: str,
    parent: dict[str, Any] | None,
    chash: str,
    job: int,
    launch_dir: Path,
    run_id: list[str],
) -> PointResult:
    """Compute one point, then record it as one MLflow run; the run ends FAILED, with an
    ``error`` tag, if the point or its figures raise."""
    started_ms = int(time.time() * 1000)
    failure: BaseException | None = None
    timing: dict[str, float] = {}
    try:
        start = time.perf_counter()
        point, cache_hit = compute(cfg, stages, launch_dir)
        timing |= {"time_point": time.perf_counter() - start, "cache_hit": float(cache_hit)}
    except Exception as err:  # recorded in the run below, then raised again
        failure = err

    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    experiment = parent["experiment_id"] if parent else tracking.experiment_id(client, cfg.tracking.experiment, uri)
    choices = HydraConfig.get().runtime.choices
    tags = {
        "config_hash": chash,
        "code_version": code_version(),
        "code_fingerprint": code_fingerprint(),
        "hydra_job_num": str(job),
        "env": stages.mdp.name,
    }
    tags |= {group: str(choices.get(group)) for group in ("attacker", "learner", "evaluator")}
    if parent:
        tags["mlflow.parentRunId"] = parent["run_id"]
    name = f"{tags['env']}-{tags['attacker']}-d{cfg.delta}-e{cfg.epsilon}-s{cfg.seed}"
    run = tracking.retry_locked(lambda: client.create_run(experiment, start_time=started_ms, tags=tags, run_name=name))
    run_id.append(run.info.run_id)
    try:
        start = time.perf_counter()
        client.log_text(run.info.run_id, OmegaConf.to_yaml(resolved), "config.yaml")
        if failure is not None:
            tracking.log_batch(client, run.info.run_id, params=tracking.flatten(resolved))
            raise failure
        tracking.log_batch(
            client,
            run.info.run_id,
            params=tracking.flatten(resolved),
            metrics=point.metrics,
            tags={"attack_status": point.demos.attack.status, "learner_converged": str(point.learned.converged)},
        )
        timing["time_logging"] = time.perf_counter() - start
        if cfg.figures:
            start = time.perf_counter()
            log_figures(client, run.info.run_id, point)
            timing["time_figures"] = time.perf_counter() - start
        if cfg.detect is not None:
            start = time.perf_counter()
            log_detection(cfg, client, run.info.run_id, point)
            timing["time_detection"] = time.perf_counter() - start
        timing["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        tracking.log_batch(client, run.info.run_id, metrics=timing)
    except BaseException as err:
        message = one_line(err)
        tracking.retry_locked(lambda: client.set_tag(run.info.run_id, "error", message))
        tracking.retry_locked(lambda: client.set_terminated(run.info.run_id, status="FAILED"))
        raise
    tracking.retry_locked(lambda: client.set_terminated(run.info.run_id, status="FINISHED"))
    return point


def compute(cfg: DictConfig, stages: Stages, launch_dir: Path) -> tuple[PointResult, bool]:
    """Run the point on the built stages; the δ-free part comes from the cache when enabled."""
    from advirl.cache import cached_demonstrations
    from advirl.experiment import demonstrations, run_point

    args = (stages.mdp, stages.attacker, cfg.epsilon, cfg.n_demos, cfg.seed, cfg.expert.alpha)
    cache_hit = False
    if cfg.cache.enabled:
        cached = cached_demonstrations(launch_dir / cfg.cache.dir)
        cache_hit = bool(cached.check_call_in_cache(*args))
        demos = cached(*args)
    else:
        demos = demonstrations(*args)
    point = run_point(
        stages.mdp,
        stages.attacker,
        stages.learner,
        stages.evaluator,
        delta=cfg.delta,
        epsilon=cfg.epsilon,
        n_demos=cfg.n_demos,
        seed=cfg.seed,
        expert_alpha=cfg.expert.alpha,
        demos=demos,
    )
    return point, cache_hit


def log_figures(client: MlflowClient, run_id: str, point: PointResult) -> None:
    if point.mdp.grid is None:
        return
    import matplotlib.pyplot as plt

    from advirl.plots import point_figure

    fig = point_figure(
        point.mdp,
        point.learned.reward,
        {
            "expert": point.demos.expert_policy,
            "adversary": point.demos.attack.policy,
            "deployed": point.deployed_policy,
        },
        point.learned.trace,
    )
    client.log_figure(run_id, fig, "figures/point.png")
    plt.close(fig)


def log_detection(cfg: DictConfig, client: MlflowClient, run_id: str, point: PointResult) -> None:
    """Score the point's mixed demonstrations with each detector; log AUROC and TPR at 5% FPR."""
    import matplotlib.pyplot as plt

    from advirl.detection.run import detect_point  # the advirl[detect] extra
    from advirl.detection.settings import VAEConfig

    if not 0 < point.is_adversarial.mean() < 1:  # e.g. the delta=0 points of a sweep
        tracking.log_batch(client, run_id, tags={"detection": "skipped: needs 0 < delta < 1"})
        return
    vae = VAEConfig(**OmegaConf.to_container(cfg.detect.vae))  # type: ignore[arg-type]
    found, figure = detect_point(point, list(cfg.detect.detectors), vae, figures=bool(cfg.figures))
    tracking.log_batch(client, run_id, metrics=found)
    if figure is not None:
        client.log_figure(run_id, figure, "figures/detection.png")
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
            f"  view: mlflow ui --backend-store-uri {ui} --host 127.0.0.1",
        ]
    )
