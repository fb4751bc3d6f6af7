"""Shared fixtures. Hypothesis runs few, deadline-free examples: the suite must stay fast."""

import os

import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=15, deadline=None, derandomize=True)
settings.register_profile("thorough", max_examples=200, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session", autouse=True)
def _isolated_compile_cache(tmp_path_factory):
    """Every test (and notebook kernel) compiles into one temporary cache, not the user's."""
    mp = pytest.MonkeyPatch()
    mp.setenv("ELGAIN_CACHE_DIR", str(tmp_path_factory.mktemp("elgain_cache")))
    yield
    mp.undo()
