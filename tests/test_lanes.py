"""The xdist lanes of tests/conftest.py: which lane a test goes to, and the guard that fails an
``in_process`` test that starts Ray."""

from __future__ import annotations

from pathlib import Path

import pytest

pytest_plugins = ["pytester"]
pytestmark = pytest.mark.in_process

CONFTEST = Path(__file__).with_name("conftest.py")

MODULE = '''
import sys, types
import pytest

pytestmark = pytest.mark.in_process


class FakeRay(types.ModuleType):
    """Stands in for ray: ``init`` marks it initialized, as a real ray.init() would."""

    def __init__(self):
        super().__init__("ray")
        self.up = False

    def init(self):
        self.up = True

    def is_initialized(self):
        return self.up

    def shutdown(self):
        self.up = False


sys.modules["ray"] = FakeRay()  # in its own interpreter: runpytest_subprocess


def test_computes():
    assert 1 + 1 == 2


def test_starts_ray():
    sys.modules["ray"].init()
'''


@pytest.fixture
def suite(pytester: pytest.Pytester) -> pytest.Pytester:
    pytester.makeconftest(CONFTEST.read_text().replace("from tests.postgres", "from postgres"))
    pytester.makepyfile(postgres="DATABASES = ()\ndef new_database(*a): pass\n")
    return pytester


def test_an_in_process_test_that_starts_ray_fails(suite: pytest.Pytester) -> None:
    suite.makepyfile(test_mod=MODULE)
    result = suite.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=2, errors=1)
    result.stdout.fnmatch_lines(["*test_starts_ray is marked in_process but started Ray*"])


def test_lanes_are_assigned_at_collection(suite: pytest.Pytester) -> None:
    suite.makepyfile(
        test_free="import pytest\npytestmark = pytest.mark.in_process\ndef test_a(): pass\n",
        test_plain="def test_b(): pass\n",
        test_long=(
            "import pytest\npytestmark = pytest.mark.xdist_group('learning')\ndef test_c(): pass\n"
        ),
    )
    items, _ = suite.inline_genitems()
    groups = {item.name: [m.args[0] for m in item.iter_markers("xdist_group")] for item in items}
    assert groups == {"test_a": [], "test_b": ["shared"], "test_c": ["learning"]}


@pytest.mark.parametrize(
    ("mark", "message"),
    [
        ("pytest.mark.xdist_group('fast')", "xdist_group must be one of"),
        (
            "[pytest.mark.in_process, pytest.mark.xdist_group('learning')]",
            "an in_process test belongs to no lane",
        ),
    ],
)
def test_a_wrong_lane_is_refused(suite: pytest.Pytester, mark: str, message: str) -> None:
    suite.makepyfile(test_bad=f"import pytest\npytestmark = {mark}\ndef test_x(): pass\n")
    result = suite.runpytest_inprocess("-p", "no:cacheprovider")
    assert result.ret != 0
    assert message in result.stdout.str() + result.stderr.str()
