import os
import sys

import pytest

from tests.postgres import DATABASES, new_database

# Headless: pygame (render_mode="human") draws into a dummy video driver.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# ``make test`` runs the suite in two lanes with pytest-xdist (``-n 2 --dist loadgroup``), one
# per core.  Three kinds of test module:
# - "learning": the long learning tests, which start nothing but their own process and run on
#   one thread (``xdist_group("learning")``); they run in order on one worker.
# - "shared": everything that starts Ray, servers, clusters or subprocesses.  They run in order
#   on one worker, because they must not meet another lane's (a ``ray.init()`` beside the
#   two-node test's ``ray start`` would join its cluster), and module-scoped Ray fixtures
#   expect their module's tests in one process.  A module is shared unless it says otherwise.
# - ``in_process``: modules whose tests only compute in this process (no Ray, server or
#   subprocess).  They have no group, so xdist hands them to whichever lane is free; the guard
#   below fails one that starts Ray after all.
# Without xdist the groups mean nothing.
LANES = ("learning", "shared")


def pytest_collection_modifyitems(config, items):
    for item in items:
        groups = [m.args[0] for m in item.iter_markers("xdist_group") if m.args]
        if groups and groups[0] not in LANES:
            raise pytest.UsageError(f"{item.nodeid}: xdist_group must be one of {LANES}")
        if groups and item.get_closest_marker("in_process"):
            raise pytest.UsageError(f"{item.nodeid}: an in_process test belongs to no lane")
        if not groups and not item.get_closest_marker("in_process"):
            item.add_marker(pytest.mark.xdist_group("shared"))


@pytest.fixture(autouse=True)
def in_process_starts_no_ray(request):
    """An ``in_process`` test may run beside the shared lane's Ray clusters: it must not start
    one of its own (it would join theirs, or theirs would join it)."""
    yield
    ray = sys.modules.get("ray")
    if request.node.get_closest_marker("in_process") and ray is not None:
        if ray.is_initialized():
            ray.shutdown()
            pytest.fail(f"{request.node.nodeid} is marked in_process but started Ray")


@pytest.fixture(scope="session", autouse=True)
def one_thread_per_lane():
    """Under xdist each lane has one core: torch's default of a thread per core would
    oversubscribe them (the learning tests set one thread themselves)."""
    if os.environ.get("PYTEST_XDIST_WORKER"):
        import torch

        torch.set_num_threads(1)
    yield


@pytest.fixture(scope="session")
def postgres():
    """One PostgreSQL server for the session (tests.postgres); each test makes its own
    database on it.  Skipped without PostgreSQL, except in CI, where that fails."""
    from tests.postgres import PostgresServer, require

    require()
    with PostgresServer() as server:
        yield server


@pytest.fixture(params=DATABASES)
def database_url(request, tmp_path):
    """The URL of a new, empty database of each kind the store supports."""
    return new_database(request, request.param, tmp_path)
