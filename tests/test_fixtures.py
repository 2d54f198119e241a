"""The Mitsuba variant fixtures of tests/conftest.py and the guard that fails a test which sets or changes the
variant without requesting one. Each check runs a tiny inner suite with pytest's ``pytester``, using a copy of
the project's conftest."""
import re
from pathlib import Path

import pytest

pytest_plugins = ["pytester"]

CONFTEST = Path(__file__).resolve().parent / "conftest.py"

# the inner tests reach the backend the way the conftest does, wherever it lives
_SET = '''
def set_variant(v):
    try:
        from tilegen_mi.system.backend import mitsuba
    except ImportError:
        from tilegen_mi.backend import mitsuba
    return mitsuba(v)
'''


@pytest.fixture
def inner(variant_scalar_rgb, request):
    """A pytester folder with the project's conftest, llvm_ad_rgb active. Both variants are loaded *before*
    ``pytester`` is created: pytester restores ``sys.modules`` to what it saw then, and Dr.Jit/Mitsuba cannot be
    imported a second time in one process (nanobind aborts)."""
    request.getfixturevalue("mi")
    pytester = request.getfixturevalue("pytester")
    pytester.makeconftest(CONFTEST.read_text())
    return pytester


def test_guard_fails_a_test_that_changes_the_variant_without_a_fixture(inner):
    inner.makepyfile(test_inner=_SET + '''
def test_switches_silently():
    set_variant("scalar_rgb")
''')
    r = inner.runpytest("-p", "no:randomly")
    r.assert_outcomes(failed=1)
    r.stdout.fnmatch_lines(["*test_inner.py::test_switches_silently changed the Mitsuba variant from "
                            "'llvm_ad_rgb' to 'scalar_rgb' without requesting a variant fixture*"
                            "Request the fixture `mi`*"])


def test_tests_that_request_a_variant_fixture_pass(inner):
    inner.makepyfile(test_inner='''
import pytest

def test_scalar(variant_scalar_rgb):
    assert variant_scalar_rgb.variant() == "scalar_rgb"

def test_mi(mi):
    assert mi.variant() == "llvm_ad_rgb"

@pytest.mark.usefixtures("variant_scalar_rgb")
def test_marker():
    import mitsuba
    assert mitsuba.variant() == "scalar_rgb"
''')
    inner.runpytest("-p", "no:randomly").assert_outcomes(passed=3)


def test_variant_seen_does_not_depend_on_test_order(inner):
    inner.makepyfile(test_inner='''
def test_scalar(variant_scalar_rgb):
    print("VARIANT test_scalar", variant_scalar_rgb.variant())

def test_llvm(mi):
    print("VARIANT test_llvm", mi.variant())

def test_llvm_again(variant_llvm_ad_rgb):
    print("VARIANT test_llvm_again", variant_llvm_ad_rgb.variant())
''')
    names = ["test_scalar", "test_llvm", "test_llvm_again"]
    seen = []
    for order in (names, names[::-1], [names[1], names[0], names[2]]):
        r = inner.runpytest("-p", "no:randomly", "-s", *(f"test_inner.py::{n}" for n in order))
        r.assert_outcomes(passed=3)
        got = re.findall(r"VARIANT (\w+) (\w+)", r.stdout.str())
        assert [n for n, _ in got] == order  # really ran in that order
        seen.append(dict(got))
    assert seen[0] == {"test_scalar": "scalar_rgb", "test_llvm": "llvm_ad_rgb", "test_llvm_again": "llvm_ad_rgb"}
    assert seen[1] == seen[0] and seen[2] == seen[0]


def test_guard_fails_first_set_and_never_imports_mitsuba_itself(pytester):
    """In a fresh process (mitsuba not imported): a test that never uses Mitsuba passes and the guard does not
    import it; a test that first sets the variant without a fixture fails."""
    pytester.makeconftest(CONFTEST.read_text())
    pytester.makepyfile(test_inner=_SET + '''
import sys

def test_no_mitsuba():
    assert "mitsuba" not in sys.modules and "drjit" not in sys.modules

def test_sets_first():
    set_variant("llvm_ad_rgb")
''')
    r = pytester.runpytest_subprocess("-p", "no:randomly", "test_inner.py::test_no_mitsuba",
                                      "test_inner.py::test_sets_first")
    r.assert_outcomes(passed=1, failed=1)
    r.stdout.fnmatch_lines(["*test_inner.py::test_sets_first first set the Mitsuba variant to 'llvm_ad_rgb' "
                            "without requesting a variant fixture*"])
