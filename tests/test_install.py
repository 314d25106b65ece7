"""The install's parts: the extras of pyproject.toml and the modules `shev_dash.extras` asks
for are the same lists; a missing extra is one line naming its install command, on the
command line and in the API; the docs site builds offline with --strict."""

import importlib.metadata
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from helpers import need

from shev_dash.service.rig import Rig

from shev_dash import extras
from shev_dash.cli import main

ROOT = Path(__file__).resolve().parents[1]


def _distribution(requirement: str) -> str:
    return re.match(r"[A-Za-z0-9_.-]+", requirement).group(0).lower()


def test_the_extras_named_in_the_code_are_the_extras_of_the_package():
    declared = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    module_to_dists = importlib.metadata.packages_distributions()
    for extra, (modules, _) in extras.EXTRAS.items():
        brought = {d.lower() for m in modules for d in module_to_dists.get(m, [])}
        assert brought == {_distribution(r) for r in declared[extra]}, extra
    assert set(extras.EXTRAS) <= set(declared)
    assert declared["all"] == [f"shev-dash[{','.join(extras.EXTRAS)}]"]


def test_a_missing_extra_is_one_line_with_the_install_command(monkeypatch, capsys, tmp_path):
    real_find_spec = extras.importlib.util.find_spec
    monkeypatch.setattr(extras.importlib.util, "find_spec", lambda name: None if name == "optuna" else real_find_spec(name))
    out = tmp_path / "study.parquet"
    assert main(["sweep", "--vary", "vehicle.mass_kg=1200,1400", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("shev-dash: error: studies: sweeps and calibrations on a Dask cluster needs the 'studies' extra "
                   "(optuna not installed): pip install 'shev-dash[studies]'")
    assert not out.exists()


def test_the_api_answers_501_for_a_missing_extra(monkeypatch, tmp_path):
    from fastapi.testclient import TestClient

    from shev_dash.server.api import create_app
    from shev_dash.live.realtime import RealtimeRunner
    from shev_dash.access import AccessPolicy
    from shev_dash.io.store import RunStore
    from shev_dash.studies.study_jobs import StudyJobs
    from shev_dash.studies.cluster import ClusterSpec
    real_find_spec = extras.importlib.util.find_spec
    monkeypatch.setattr(extras.importlib.util, "find_spec", lambda name: None if name == "distributed" else real_find_spec(name))
    store = RunStore(tmp_path)
    policy = AccessPolicy("t" * 32)
    app = create_app(Rig(RealtimeRunner(), store, studies=StudyJobs(tmp_path / "studies", ClusterSpec())), policy)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        answer = client.post("/api/sweeps", json={"vary": {"vehicle.mass_kg": [1200, 1400]}},
                             headers={"Authorization": f"Bearer {policy.token}"})
    assert answer.status_code == 501
    assert "pip install 'shev-dash[studies]'" in answer.text and "distributed not installed" in answer.text


@pytest.mark.slow
def test_the_docs_site_builds_offline_and_strict(tmp_path):
    """mkdocs --strict fails on a broken link or a page missing from the nav."""
    need("mkdocs")
    need("material")
    done = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert done.returncode == 0, done.stderr[-3000:]
    index = (tmp_path / "site" / "index.html").read_text()
    assert "fonts.googleapis.com" not in index  # nothing fetched when the site is read offline
    for page in ("tutorial", "model", "figures", "layout", "install", "board"):
        assert (tmp_path / "site" / page / "index.html").is_file(), page


def test_a_benchmark_that_needs_the_test_extra_says_so_at_once(monkeypatch, capsys):
    """`bench dashboard` without psutil ran 66 s before a ModuleNotFoundError."""
    real_find_spec = extras.importlib.util.find_spec
    monkeypatch.setattr(extras.importlib.util, "find_spec", lambda name: None if name == "psutil" else real_find_spec(name))
    assert main(["bench", "dashboard"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("shev-dash: error: bench: bench dashboard") and "psutil not installed" in err
    assert "pip install -e '.[test]'" in err and "\n" not in err
