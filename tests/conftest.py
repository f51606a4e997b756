"""Shared test set-up: the `slow` marker is skipped unless `--runslow` (or `-m slow`) is given."""

import os

import pytest

# Tests must not depend on the machine's thread count; keep torch/BLAS from oversubscribing 2 cores.
os.environ.setdefault("OMP_NUM_THREADS", "1")


def pytest_addoption(parser):
    parser.addoption("--runslow", action="store_true", default=False, help="also run tests marked slow")


def pytest_collection_modifyitems(config, items):
    if config.getoption("--runslow") or "slow" in (config.getoption("-m") or ""):
        return
    skip_slow = pytest.mark.skip(reason="slow: run with --runslow")
    for item in items:
        if "slow" in item.keywords:
            item.add_marker(skip_slow)
