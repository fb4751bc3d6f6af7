"""Fixtures of the design tests: the shipped example's three designs (computed once per module
that asks for them) and specs derived from the example."""

from __future__ import annotations

import copy
import tomllib

import pytest

from elgain_opt.design.gain_design import design
from elgain_opt.design.problem import prepare
from elgain_opt.design.spec import PerformanceSpec, default_spec_path

SPEC_DATA = tomllib.loads(default_spec_path().read_text())


def _spec_with(**changes) -> PerformanceSpec:
    data = copy.deepcopy(SPEC_DATA)
    for key, value in changes.items():
        table, _, name = key.partition("__")
        if name:
            data["spec"].setdefault(table, {})[name] = value
        else:
            data["spec"][table] = value
    return PerformanceSpec.from_dict(data)


@pytest.fixture(scope="session")
def spec_with():
    """The shipped example with ``table__key=value`` changes (``spec_with(limits__torque=15)``)."""
    return _spec_with


@pytest.fixture(scope="session")
def paper():
    return design(None, objective="paper")


@pytest.fixture(scope="session")
def bound():
    return design(None, objective="bound")


@pytest.fixture(scope="session")
def tracking():
    return design(None, objective="tracking")


@pytest.fixture(scope="session")
def problem():
    return prepare(PerformanceSpec.from_toml())
