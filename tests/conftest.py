import os
import sys

import pytest

from tests.postgres import DATABASES, new_database

# Headless: pygame (render_mode="human") draws into a dummy video driver.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# ``make test`` runs the suite in two lanes with pytest-xdist (``-n 2 --dist loadgroup``), one
# per core.  Two kinds of test module:
# - ``in_process``: the module's tests only compute in this process (no Ray, server, cluster
#   or subprocess), the long learning tests included.  They have no group: xdist hands each
#   test to whichever lane is free.  The guard below fails one that leaves Ray started.
# - every other module is a group of its own (``xdist_group`` by module name), so its tests
#   and its module-scoped Ray instance, server or cluster stay in one lane.  Two such modules
#   may run at once: each starts its own local Ray, and the tests' ``ray start`` clusters
#   keep their address file in a private RAY_TMPDIR (tests.serving.ray_env), where a plain
#   ``ray.init()`` in the other lane cannot find and join them.
# Without xdist the groups mean nothing.


def pytest_collection_modifyitems(config, items):
    for item in items:
        if any(item.iter_markers("xdist_group")):
            raise pytest.UsageError(
                f"{item.nodeid}: xdist groups are set by tests/conftest.py (one per module); "
                "mark a module in_process or leave it unmarked"
            )
        if not item.get_closest_marker("in_process"):
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))
    # The longest first, so that no lane is left with one at the end while the other idles:
    # every module with a ``slow`` test, whole (its module-scoped fixtures start once), and
    # every ``slow`` in_process test, then the rest, each in collection order.
    slow_modules = {
        item.module.__name__
        for item in items
        if item.get_closest_marker("slow") and not item.get_closest_marker("in_process")
    }

    def rank(item: pytest.Item) -> int:
        if item.get_closest_marker("in_process"):
            return 0 if item.get_closest_marker("slow") else 1
        return 0 if item.module.__name__ in slow_modules else 1

    items.sort(key=rank)


@pytest.fixture(autouse=True)
def in_process_starts_no_ray(request):
    """An ``in_process`` test says it starts nothing, so xdist may split its module over both
    lanes: one that leaves Ray started (which its neighbours would then share) fails."""
    yield
    ray = sys.modules.get("ray")
    if request.node.get_closest_marker("in_process") and ray is not None:
        if ray.is_initialized():
            ray.shutdown()
            pytest.fail(f"{request.node.nodeid} is marked in_process but started Ray")


@pytest.fixture(scope="module", autouse=True)
def modules_stop_their_ray(request):
    """A module that starts Ray stops it (its own fixtures tear down first): otherwise the
    next module in its lane, in_process or not, would run inside that Ray."""
    yield
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        ray.shutdown()
        pytest.fail(f"{request.module.__name__} left Ray started")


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
