"""Shared pytest setup: the kit is imported as installed (``pip install -e ".[test]"``), as ``uavarm.*``."""
import os
import pickle
from pathlib import Path

import pytest


def _build_into(folder: Path):
    from uavarm.build.build import build_all

    return build_all(folder)


@pytest.fixture(scope="session")
def session_build(tmp_path_factory, worker_id):
    """The kit's FMUs as ``uavarm build`` writes them, built once per test session: the three
    pythonfmu FMUs (a list of BuiltFmu) in a folder, their native twins in its ``native/`` and
    their FMI 3.0 twins in ``fmi3/``. Every test that needs the kit's FMUs as built takes them
    from here: a build of all three platforms costs about a minute.

    Under pytest-xdist the workers share one build: the first to need it builds into the
    session's common temporary folder under a file lock, the others wait for it and read the
    list of what it built (one build's CPU instead of one per worker)."""
    if worker_id == "master":  # no xdist (-n 0)
        return _build_into(tmp_path_factory.mktemp("fmus"))
    try:
        import fcntl
    except ImportError:  # no flock (Windows): each worker builds its own
        return _build_into(tmp_path_factory.mktemp("fmus"))
    root = tmp_path_factory.getbasetemp().parent  # common to the session's workers
    done = root / "session_fmus.pickle"
    with open(root / "session_fmus.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not done.is_file():
                built = _build_into(root / "session_fmus")
                tmp = done.with_suffix(f".{os.getpid()}")
                tmp.write_bytes(pickle.dumps(built))
                tmp.replace(done)
            return pickle.loads(done.read_bytes())
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


@pytest.fixture(scope="session")
def built_fmus(session_build):
    """The session's pythonfmu FMUs: {model name: BuiltFmu}."""
    return {f.name: f for f in session_build}


@pytest.fixture(scope="session")
def dist(built_fmus):
    """The folder holding the session's built FMUs."""
    return next(iter(built_fmus.values())).path.parent
