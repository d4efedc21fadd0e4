"""Blocks of points: derived configs equal Hydra's, grouping by the δ-free part, the progress display."""

import io
import itertools
import sys
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf, open_dict, read_write

from advirl.app import CONF_DIR
from advirl.progress import SweepProgress
from advirl.tasks import Composer, Job, OverrideSplitter, delta_free, depends_on_delta, group_jobs


@pytest.fixture(scope="module")
def hydra_env():
    with initialize_config_dir(config_dir=CONF_DIR, version_base="1.3"):
        master = compose("config", overrides=["+experiment=thesis_cliffworld"], return_hydra_config=True)
        yield master, GlobalHydra.instance().config_loader()


def _full(loader, master, overrides):
    """Hydra's own composition of one job, as the joblib launcher does it, without the hydra node."""
    cfg = loader.load_sweep_config(master, list(overrides))
    choices = dict(cfg.hydra.runtime.choices)
    with read_write(cfg), open_dict(cfg):
        del cfg["hydra"]
    return OmegaConf.to_container(cfg, resolve=True), choices


JOBS = [
    [f"delta={d}", f"epsilon={e}", f"attacker={a}", f"seed={s}", f"env.horizon={h}"]
    for d, e, a, s, h in itertools.product([0, 0.25], [1.0, 5], ["qclp", "random"], [0, 7], [10, 6])
] + [["delta=0.5", "+attacker.solver_options.max_iter=50", "evaluator.n_eval=3"], ["delta=0.1", "env=fourrooms"]]


def test_derived_configs_equal_hydras_full_composition(hydra_env):
    master, loader = hydra_env
    splitter = OverrideSplitter(loader)
    tasks = group_jobs(JOBS, 0, splitter)
    composer = Composer(loader, master)
    checked = 0
    for task in tasks:
        for job in task.jobs:
            derived, choices = composer.job_config(task.signature, job)
            expected, expected_choices = _full(loader, master, job.overrides)
            assert OmegaConf.to_container(derived, resolve=True) == expected, job.overrides
            assert choices == expected_choices
            checked += 1
    assert checked == len(JOBS)
    # Four signatures: the two attackers, the +solver_options edit, and env=fourrooms.
    assert len({t.signature for t in tasks}) == 4


def _rest(job, *keys):
    return tuple(o for o in job.overrides if o.split("=")[0] not in keys)


def test_jobs_that_differ_only_in_delta_and_seed_share_a_task(hydra_env):
    _, loader = hydra_env
    jobs = [[f"delta={d}", f"seed={s}", f"epsilon={e}"] for s in range(3) for e in (1, 5) for d in (0, 0.1, 0.2)]
    for seeds, sizes in [(1, [3] * 6), (2, [6, 3] * 2), (5, [9, 9])]:
        tasks = group_jobs(jobs, 10, OverrideSplitter(loader), seeds_per_task=seeds)
        assert [len(t.jobs) for t in tasks] == sizes
        for task in tasks:  # whole blocks of δ, which differ in nothing but the seed
            assert len({_rest(j, "delta", "seed") for j in task.jobs}) == 1
            blocks = {_rest(j, "delta") for j in task.jobs}
            assert all(sum(_rest(j, "delta") == b for j in task.jobs) == 3 for b in blocks)
        assert sorted(j.num for t in tasks for j in t.jobs) == list(range(10, 28))
    # Six blocks: at least four tasks leaves one block a task, at least three two blocks.
    for least, sizes in [(4, [3] * 6), (3, [6, 3] * 2)]:
        assert [len(t.jobs) for t in group_jobs(jobs, 0, OverrideSplitter(loader), min_tasks=least)] == sizes
    small = group_jobs(jobs, 0, OverrideSplitter(loader), points_per_task=2)
    assert sorted(len(t.jobs) for t in small) == [1] * 6 + [2] * 6
    assert all(len({_rest(j, "delta") for j in t.jobs}) == 1 for t in small)
    with pytest.raises(ValueError, match="points_per_task"):
        group_jobs(jobs, 0, OverrideSplitter(loader), points_per_task=0)
    with pytest.raises(ValueError, match="seeds_per_task"):
        group_jobs(jobs, 0, OverrideSplitter(loader), seeds_per_task=0)


def test_an_attack_that_depends_on_delta_makes_blocks_of_one_delta_that_still_share_a_task_by_seed(hydra_env):
    master, loader = hydra_env
    jobs = [
        [f"delta={d}", f"seed={s}", f"attacker={a}"]
        for a in ("qclp", "learner_aware")
        for s in range(2)
        for d in (0, 0.1, 0.2)
    ]
    composer, splitter = Composer(loader, master), OverrideSplitter(loader)
    tasks = group_jobs(jobs, 0, splitter, delta_free=delta_free(composer))
    by_attacker = {a: [t for t in tasks if f"attacker={a}" in t.jobs[0].overrides] for a in ("qclp", "learner_aware")}
    # qclp: the six jobs in one task, blocks of three deltas; learner_aware: one delta a task, both seeds in it.
    assert [len(t.jobs) for t in by_attacker["qclp"]] == [6]
    assert sorted(len(t.jobs) for t in by_attacker["learner_aware"]) == [2, 2, 2]
    for task in by_attacker["learner_aware"]:
        assert len({_rest(j, "seed") for j in task.jobs}) == 1  # one delta, both seeds
    assert sorted(j.num for t in tasks for j in t.jobs) == list(range(12))
    assert [len(t.jobs) for t in group_jobs(jobs, 0, splitter)] == [6, 6]  # what the default assumes


def test_whether_an_attack_depends_on_delta_is_read_from_its_class_after_the_target_check(hydra_env):
    master, loader = hydra_env
    composer = Composer(loader, master)

    def composed(*overrides):
        return composer.job_config(OverrideSplitter(loader).signature(overrides), Job(0, overrides))[0]

    assert depends_on_delta(composed("attacker=learner_aware")) is True
    assert depends_on_delta(composed("attacker=qclp")) is False
    # A target outside the allowed packages is not imported to ask: its job fails on its own.
    assert "wave" not in sys.modules
    assert depends_on_delta(composed("attacker=qclp", "attacker._target_=wave.open")) is False
    assert "wave" not in sys.modules


def test_progress_without_a_terminal_prints_a_line_every_five_percent():
    out = io.StringIO()
    progress = SweepProgress(40, workers=2, stream=out, tty=False)
    for i in range(40):
        progress.update(["finished", "failed", "skipped", "finished"][i % 4])
    table = progress.close()
    lines = out.getvalue().splitlines()
    ticks = [line for line in lines if line.startswith("advirl sweep: ") and "/40 points" in line]
    assert [int(line.split()[2].split("/")[0]) for line in ticks] == list(range(2, 41, 2))
    assert "20 finished, 10 failed, 10 skipped" in ticks[-1]
    assert table in out.getvalue() and "40 points in" in table
    assert [line.split() for line in table.splitlines()[1:4]] == [
        ["finished", "20"],
        ["failed", "10"],
        ["skipped", "10"],
    ]


MAP = "#####\n#S.G#\n#.B.#\n#####\n"
#: Jobs of every override kind; the first two share a signature and set a dict-valued key,
#: so a derivation that merged into the previous job's config would give the second G = 5.
KINDS = [
    ["env=grid", "env.layout=MAP", "env.rewards={goal:5}", "delta=0.1"],
    ["env=grid", "env.layout=MAP", "env.rewards={hazard:-1}", "delta=0.2"],
    ["env=grid", "env.layout=MAP", "env.rewards={X:2}", "delta=0.3"],  # refused by Hydra (a new key in a struct dict)
    ["env=grid", "env.layout=MAP", "env.absorbing=[G,B]", "delta=0.1"],  # a list value
    ["env=grid", "env.layout=MAP", "env.absorbing=[]", "delta=0.2"],
    ["env=grid", "env.layout=MAP", "~env.rewards.goal", "delta=0.2"],  # ~key
    ["attacker.solver_options={max_iter:20}", "seed=2"],  # refused likewise
    ["+attacker.solver_options.max_iter=50", "seed=3"],  # +key
    ["++attacker.solver_options.max_iter=60", "seed=4"],  # ++key
    ["++evaluator.n_eval=7", "seed=5"],  # ++ on a key that exists
    ["+detect=default", "~detect", "seed=6"],  # a group added, then deleted
    ["epsilon=${delta}", "delta=0.3"],  # interpolations, resolved per job
    ["epsilon=${n_demos}", "delta=0.4", "n_demos=9"],
    ["epsilon=2", "delta=0.4", "n_demos=9"],
    ["expert={alpha:0.5}", "seed=7"],  # a dict on a structured node
    ["expert={alpha:2}", "seed=8"],
    ["hydra.searchpath=[file://TESTCONF]", "env=mortal", "env.once={a:1}", "delta=0.1"],  # dicts on a null
    ["hydra.searchpath=[file://TESTCONF]", "env=mortal", "env.once={b:2}", "delta=0.2"],
]


@pytest.fixture
def kinds(tmp_path):
    layout = tmp_path / "map.txt"
    layout.write_text(MAP)
    conf = Path(__file__).resolve().parent / "conf"
    return [[o.replace("MAP", str(layout)).replace("TESTCONF", str(conf)) for o in job] for job in KINDS]


@pytest.mark.parametrize("order", ["forward", "reversed"])
def test_derived_configs_equal_hydras_for_every_override_kind_in_either_order(hydra_env, kinds, order):
    master, loader = hydra_env
    jobs = kinds if order == "forward" else kinds[::-1]
    splitter = OverrideSplitter(loader)
    composer = Composer(loader, master)  # one worker's composer, reused by every job in turn
    checked = 0
    for task in group_jobs(jobs, 0, splitter, points_per_task=1):
        for job in task.jobs:
            try:
                expected = _full(loader, master, job.overrides)[0]
            except Exception as err:  # Hydra refuses it: so must the derivation, and leave no trace
                with pytest.raises(type(err)):
                    composer.job_config(task.signature, job)
                continue
            derived, _ = composer.job_config(task.signature, job)
            assert OmegaConf.to_container(derived, resolve=True) == expected, job.overrides
            checked += 1
    assert checked == len(jobs) - 2  # the two refused ones
    # The reproduction, as Hydra composes it: the second job's G is the default.
    second = _full(loader, master, kinds[1])[0]["env"]["rewards"]
    assert second["goal"] == 1.0 and second["hazard"] == -1.0
