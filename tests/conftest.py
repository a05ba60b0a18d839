"""Shared pytest setup: the kit is imported as installed (``pip install -e ".[test]"``), as ``uavarm.*``."""
import pytest


@pytest.fixture(scope="session")
def built_fmus(tmp_path_factory):
    """The kit's three FMUs, built once per test session: {model name: BuiltFmu}."""
    from uavarm.build.build import build_all

    out = tmp_path_factory.mktemp("fmus")
    return {f.name: f for f in build_all(out)}


@pytest.fixture(scope="session")
def dist(built_fmus):
    """The folder holding the session's built FMUs."""
    return next(iter(built_fmus.values())).path.parent
