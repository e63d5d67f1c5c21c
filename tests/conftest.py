import os

import pytest

from tests.postgres import DATABASES, new_database

# Headless: pygame (render_mode="human") draws into a dummy video driver.
os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

# ``make test`` runs the suite in two lanes with pytest-xdist (``-n 2 --dist loadgroup``), one
# per core.  The "learning" lane holds the long learning tests that start nothing but their
# own process and run on one thread (they mark themselves ``xdist_group("learning")``); every
# other test is in the "shared" lane and runs in order on the other worker, because they start
# Ray, servers and clusters that must not meet another lane's (a ``ray.init()`` beside the
# two-node test's ``ray start`` would join its cluster), and module-scoped Ray fixtures
# expect their module's tests in one process.  Without xdist the groups mean nothing.
LANES = ("learning", "shared")


def pytest_collection_modifyitems(config, items):
    for item in items:
        groups = [m.args[0] for m in item.iter_markers("xdist_group") if m.args]
        if not groups:
            item.add_marker(pytest.mark.xdist_group("shared"))
        elif groups[0] not in LANES:
            raise pytest.UsageError(f"{item.nodeid}: xdist_group must be one of {LANES}")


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
