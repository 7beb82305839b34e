"""Fixtures of the browser tests: headless Debian chromium driven by Python playwright."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# The flags that make Debian's chromium package run headless under Python playwright here
# (software WebGL, no sandbox, no network services); the same list the screenshot tool uses.
from oidviz.app.screenshot import CHROMIUM_ARGS

CHROMIUM = Path(os.environ.get("OIDVIZ_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = Path(__file__).resolve().parents[2] / "test-artifacts"


@pytest.fixture(scope="session")
def browser():
    if not CHROMIUM.exists():
        pytest.skip(f"{CHROMIUM} missing: install Debian's chromium (apt-get install chromium)")
    sync_api = pytest.importorskip("playwright.sync_api")
    with sync_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory) -> Path:
    """Two synthetic trials with straight segments (``oidviz generate``).

    Seed 3 without tracking noise or dropouts: at the default noise the insect inverse is
    mostly "infeasible" (no Q̂/R̂ at all); here trial 1 gives weights for most crops (about
    60% of those near the ones the browser test drags to, measured), and the test
    picks crops whose neighbourhood gives weights, so it reads real Q̂/R̂ back from the .rrd.
    """
    from ..app_rrd import generate

    return generate(
        tmp_path_factory.mktemp("ds") / "d.h5", trials=2, seed=3, tracking_noise=0.0, dropouts=0.0
    )
