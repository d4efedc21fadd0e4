"""The MLflow UI on a small sweep's store, in a headless Chromium: the runs table lists the
sweep's child runs, and a run's compact figure loads. Needs Debian's chromium and
chromium-driver and the `ui` extra (selenium); `.ci/run` installs them and sets
ADVIRL_REQUIRE_BROWSER=1, so that a missing piece fails there instead of skipping."""

import os
import shutil
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest

from tests.cluster.services import free_port, mlflow_server_env
from tests.shared import shared
from tests.test_app import advirl, runs

#: The README's picture of a run's figure in the UI is this test's screenshot, saved where
#: ADVIRL_UI_SCREENSHOT says: ADVIRL_UI_SCREENSHOT=docs/ui/run_figure.png pytest tests/test_ui.py
SCREENSHOT = os.environ.get("ADVIRL_UI_SCREENSHOT")
CHROME_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--hide-scrollbars",
    "--window-size=1400,1000",
]


def _require():
    missing = [c for c in ("/usr/bin/chromium", "/usr/bin/chromedriver") if not Path(c).exists()]
    try:
        import selenium  # noqa: F401
    except ImportError:
        missing.append("python module selenium (the `ui` extra)")
    if missing:
        message = f"not installed: {', '.join(missing)} (.ci/run installs them)"
        if os.environ.get("ADVIRL_REQUIRE_BROWSER") == "1":
            pytest.fail(message)
        pytest.skip(message)


@shared
def ui(tmp_path_factory):
    """A 4-point sweep's store, served by `mlflow ui` on the loopback; yields its URL and folder."""
    _require()
    folder = tmp_path_factory.mktemp("ui")
    advirl(
        folder,
        "--multirun",
        "n_demos=40",
        "evaluator.n_eval=5",
        "tracking.report=false",
        "seed=0,1",
        "delta=0,0.5",
        "hydra.launcher.n_jobs=1",
    )
    port = free_port()
    server = subprocess.Popen(
        [
            str(Path(sys.executable).with_name("mlflow")),
            "ui",
            "--backend-store-uri",
            f"sqlite:///{folder}/mlruns/mlflow.db",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
        ],
        cwd=folder,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
        env=mlflow_server_env(),
    )
    url = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"{url}/health", timeout=2).close()
                break
            except OSError:
                if time.monotonic() > deadline or server.poll() is not None:
                    raise RuntimeError("mlflow ui did not start") from None
                time.sleep(0.3)
        yield url, folder
    finally:
        os.killpg(server.pid, 15)
        server.wait(timeout=30)


@shared
def browser(tmp_path_factory):
    _require()
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = "/usr/bin/chromium"
    for flag in [*CHROME_FLAGS, f"--user-data-dir={tmp_path_factory.mktemp('chromium')}"]:
        options.add_argument(flag)
    driver = webdriver.Chrome(service=Service("/usr/bin/chromedriver"), options=options)
    driver.set_page_load_timeout(60)
    yield driver
    driver.quit()


def _wait(driver, predicate, what, timeout=60):
    from selenium.webdriver.support.ui import WebDriverWait

    return WebDriverWait(driver, timeout, poll_frequency=0.25).until(lambda d: predicate(d), message=what)


def test_the_runs_table_lists_the_sweeps_child_runs(ui, browser):
    from selenium.webdriver.common.by import By

    url, folder = ui
    children = [r for r in runs(folder) if "mlflow.parentRunId" in r.data.tags]
    assert len(children) == 4
    experiment = children[0].info.experiment_id
    browser.get(f"{url}/#/experiments/{experiment}/runs?workflowType=machine_learning")
    parent = _wait(
        browser,
        lambda d: d.find_elements(By.XPATH, "//*[starts-with(normalize-space(.), 'sweep ')]"),
        "the sweep's parent row",
    )
    expand = parent[0].find_elements(
        By.XPATH, "./ancestor::*[@role='row'][1]//button | ./ancestor::*[@role='row'][1]//*[@role='button']"
    )
    assert expand, "no control to expand the parent row"
    expand[0].click()
    names = {r.info.run_name for r in children}
    _wait(browser, lambda d: all(name in d.page_source for name in names), f"the child runs {sorted(names)}")


#: The runs table's headers a user compares, as the UI labels them (advirl.tracking.COMPARED_COLUMNS).
COMPARED = ["delta", "epsilon", "attacker", "learner", "defence", "return_deployed", "return_relearned", "seed"]


def test_the_runs_page_a_run_points_to_opens_with_the_compared_columns(ui, browser):
    from advirl import tracking

    url, folder = ui
    (parent,) = [r for r in runs(folder) if r.data.tags.get("advirl.sweep") == "true"]
    assert parent.info.run_name.startswith("sweep seed=0,1 delta=0,0.5 at ")  # named by what it sweeps
    single = advirl(folder, "n_demos=40", "evaluator.n_eval=5", "figures=false")
    page = tracking.runs_page(url, parent.info.experiment_id)
    assert page.removeprefix(url) in single.stdout  # the page the run's summary names
    browser.set_window_size(2600, 1000)  # every column in view: the table draws only those that are
    try:
        browser.get(page)
        script = "return [...document.querySelectorAll('[role=columnheader]')].map(e => e.innerText.trim())"
        headers = _wait(
            browser,
            lambda d: set(COMPARED) <= set(d.execute_script(script)) and d.execute_script(script),
            f"the column headers {COMPARED}",
        )
        assert "Run Name" in headers
        _wait(browser, lambda d: parent.info.run_name in d.page_source, "the sweep's parent row, by its name")
        time.sleep(0.5)
        shot = folder / "runs_list.png"
        browser.save_screenshot(str(shot))
        assert shot.stat().st_size > 10_000
        if SCREENSHOT:
            shutil.copyfile(shot, Path(SCREENSHOT).with_name("runs_list.png"))
    finally:
        browser.set_window_size(1400, 1000)


def test_a_runs_compact_figure_loads_in_the_ui(ui, browser):
    url, folder = ui
    child = next(r for r in runs(folder) if "mlflow.parentRunId" in r.data.tags and r.data.params["delta"] == "0.5")
    run_id, experiment = child.info.run_id, child.info.experiment_id
    browser.get(f"{url}/#/experiments/{experiment}/runs?workflowType=machine_learning")  # the training view
    browser.get(f"{url}/#/experiments/{experiment}/runs/{run_id}/artifacts/figures/compact.png")
    # The artifact viewer shows the file it fetched as a blob: the widest such image, once decoded.
    script = (
        "return Math.max(0, ...[...document.images].filter(i => i.src.startsWith('blob:') && i.complete)"
        ".map(i => i.naturalWidth))"
    )
    width = _wait(browser, lambda d: d.execute_script(script), "the compact figure's image")
    assert width >= 300  # the picture itself, not a broken-image icon
    time.sleep(0.5)  # let the page settle for the picture
    shot = folder / "run_figure.png"
    browser.save_screenshot(str(shot))
    assert shot.stat().st_size > 10_000
    if SCREENSHOT:
        Path(SCREENSHOT).parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(shot, SCREENSHOT)
