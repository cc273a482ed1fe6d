"""Shared fixtures. Town builds go to a per-session cache so tests never see a stale one."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

LIBRARY = Path(__file__).resolve().parent.parent / "sumo_scenarios" / "library"


@pytest.fixture(scope="session", autouse=True)
def _session_cache(tmp_path_factory):
    cache = tmp_path_factory.mktemp("cache")
    old = os.environ.get("XDG_CACHE_HOME")
    os.environ["XDG_CACHE_HOME"] = str(cache)
    yield cache
    if old is None:
        os.environ.pop("XDG_CACHE_HOME", None)
    else:
        os.environ["XDG_CACHE_HOME"] = old


@pytest.fixture(scope="session")
def library() -> Path:
    return LIBRARY
