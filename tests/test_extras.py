"""dahl_gym.extras.needs: a missing optional package is reported by name with its install line."""

import pytest

from dahl_gym.extras import INSTALL, needs


def test_a_missing_extra_names_what_needs_it_and_the_install_line():
    with pytest.raises(ImportError) as info:
        with needs("identification needs scipy", "identify"):
            import dahl_gym_no_such_module  # noqa: F401
    assert (
        str(info.value)
        == f"identification needs scipy (the 'identify' extra): {INSTALL['identify']}"
    )
    assert isinstance(info.value.__cause__, ModuleNotFoundError)  # the original error is kept


def test_a_core_dependency_gets_its_hint_and_a_present_module_passes():
    with pytest.raises(ImportError, match=r"^figures need matplotlib: pip install matplotlib$"):
        with needs("figures need matplotlib", hint="pip install matplotlib"):
            import dahl_gym_no_such_module  # noqa: F401
    with needs("never raised", "rl"):
        import json  # noqa: F401


def test_every_extra_named_in_the_tree_has_an_install_line():
    import re
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    named = set()
    for path in root.glob("*/**/*.py"):
        named |= set(re.findall(r'needs\([^)]*?"\s*,\s*"(\w+)"\)', path.read_text()))
    assert named and named <= set(INSTALL), named - set(INSTALL)
