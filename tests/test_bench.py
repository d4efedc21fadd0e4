"""The benchmark's quick form as a smoke test: both sides of every comparison agree (no timings asserted)."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "bench.py"


@pytest.mark.slow
def test_quick_benchmark_sides_agree(tmp_path):
    out = tmp_path / "quick.json"
    proc = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--out", str(out)],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=1200,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    rows = json.loads(out.read_text())["rows"]
    assert {r["bench"] for r in rows} == {
        "learner",
        "learners",
        "learner_aware",
        "batch",
        "start",
        "attack",
        "attack_build",
        "baseline",
        "compose",
        "tracking",
        "cli",
        "scaling",
        "sweep",
    }
    assert all(r["agree"] for r in rows), [r["check"] for r in rows if not r["agree"]]
    # The scaling rows come with their log-log figure next to the JSON.
    from PIL import Image

    assert Image.open(out.with_suffix(".png")).size[0] > 300
