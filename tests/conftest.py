"""Shared fixtures. Hypothesis runs few, deadline-free examples: the suite must stay fast."""

import os
import re
from pathlib import Path

import pytest
from hypothesis import settings

settings.register_profile("ci", max_examples=15, deadline=None, derandomize=True)
settings.register_profile("thorough", max_examples=200, deadline=None)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture(scope="session", autouse=True)
def _isolated_compile_cache(tmp_path_factory):
    """Every test (and notebook kernel) compiles into one temporary cache, not the user's.

    Under pytest-xdist the workers share it (their base temporaries are siblings): the
    caches publish by atomic rename, so a record one worker made is a hit for the other
    instead of a second cold design."""
    mp = pytest.MonkeyPatch()
    base = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        base = base.parent
    path = base / "elgain_cache"
    path.mkdir(exist_ok=True)
    mp.setenv("ELGAIN_CACHE_DIR", str(path))
    yield
    mp.undo()


# ---- the CLI's documented JSON keys (docs/architecture.md) ---------------------------------
ARCHITECTURE = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"


def documented_keys() -> dict[str, list[tuple[str, str]]]:
    """Command -> [(key, when)] from the key tables of docs/architecture.md, "Command line"."""
    text = ARCHITECTURE.read_text().split("\n## Command line", 1)[1]
    out = {}
    for block in re.split(r"^### ", text, flags=re.M)[1:]:
        head = re.match(r"`elgain ([a-z-]+)", block)
        if head is None:
            continue
        rows = []
        for line in block.splitlines():
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            if line.startswith("| `") and len(cells) >= 3:
                rows += [(key, cells[1]) for key in re.findall(r"`([^`]+)`", cells[0])]
        out[head.group(1)] = rows
    return out


def _lookup(data, path: str):
    """data at a dotted path ("a.b", "a[].b": the first item); KeyError when absent."""
    for part in path.split("."):
        if part.endswith("[]"):
            data = data[part[:-2]]
            if not data:
                return None
            data = data[0]
        else:
            data = data[part]
        if data is None:
            return None
    return data


@pytest.fixture(scope="session")
def cli_documented_keys():
    """Command -> [(key, when)] documented in docs/architecture.md."""
    return documented_keys()


@pytest.fixture(scope="session")
def json_contract():
    """``check(command, data)``: the command's real --json object has exactly the documented
    top-level keys (those documented "always" must be there) and every documented nested key."""
    docs = documented_keys()

    def check(command: str, data: dict) -> None:
        rows = docs[command]
        top = {k for k, _ in rows if "." not in k and "[" not in k}
        always = {k for k, when in rows if k in top and when == "always"}
        assert not set(data) - top, f"undocumented keys of {command}: {set(data) - top}"
        assert not always - set(data), f"documented but missing: {always - set(data)}"
        for key, _ in rows:
            if key not in top and data.get(re.split(r"[.\[]", key)[0]) is not None:
                _lookup(data, key)  # raises KeyError for a documented key that is not there

    return check
