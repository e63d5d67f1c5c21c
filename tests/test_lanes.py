"""The xdist groups of tests/conftest.py: which tests must share a lane, and the guards that
fail an ``in_process`` test, or a module, that leaves Ray started."""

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


def test_a_module_that_leaves_ray_started_fails(suite: pytest.Pytester) -> None:
    # Not in_process: its tests may start Ray, but the module must stop it before the next
    # module of its lane runs (as tests/test_benchmarks_smoke.py once did not).
    leaky = MODULE.replace("pytestmark = pytest.mark.in_process\n", "")
    tidy = leaky + "\n\n@pytest.fixture(scope='module', autouse=True)\ndef stop():\n"
    tidy += "    yield\n    sys.modules['ray'].shutdown()\n"
    suite.makepyfile(test_leaky=leaky, test_tidy=tidy)
    result = suite.runpytest_subprocess("-p", "no:cacheprovider")
    result.assert_outcomes(passed=4, errors=1)
    result.stdout.fnmatch_lines(
        ["*ERROR at teardown of test_starts_ray*", "*test_leaky left Ray started*"]
    )
    assert "test_tidy left" not in result.stdout.str()


def test_each_module_that_starts_something_is_a_group_of_its_own(suite: pytest.Pytester) -> None:
    suite.makepyfile(
        test_free="import pytest\npytestmark = pytest.mark.in_process\ndef test_a(): pass\n",
        test_ray="def test_b(): pass\ndef test_c(): pass\n",
        test_server="def test_d(): pass\n",
    )
    items, _ = suite.inline_genitems()
    groups = {item.name: [m.args[0] for m in item.iter_markers("xdist_group")] for item in items}
    assert groups == {
        "test_a": [],
        "test_b": ["test_ray"],
        "test_c": ["test_ray"],
        "test_d": ["test_server"],
    }


def test_a_group_set_by_hand_is_refused(suite: pytest.Pytester) -> None:
    suite.makepyfile(
        test_bad="import pytest\npytestmark = pytest.mark.xdist_group('mine')\ndef test_x(): pass\n"
    )
    result = suite.runpytest_inprocess("-p", "no:cacheprovider")
    assert result.ret != 0
    assert "xdist groups are set by tests/conftest.py" in result.stdout.str() + result.stderr.str()


def test_the_slow_tests_and_their_modules_come_first(suite: pytest.Pytester) -> None:
    suite.makepyfile(
        test_a="def test_a1(): pass\n",
        test_b="import pytest\ndef test_b1(): pass\n@pytest.mark.slow\ndef test_b2(): pass\n",
        test_c=(
            "import pytest\npytestmark = pytest.mark.in_process\ndef test_c1(): pass\n"
            "@pytest.mark.slow\ndef test_c2(): pass\n"
        ),
    )
    result = suite.runpytest_inprocess("--collect-only", "-q", "-p", "no:cacheprovider")
    order = [line.split("::")[1] for line in result.stdout.lines if "::" in line]
    # test_b's module is slow and moves whole; of test_c only its slow test moves.
    assert order == ["test_b1", "test_b2", "test_c2", "test_a1", "test_c1"]
