"""The standing attack on the model file (docs/bad-input.md, "Model files: the standing
attack").  Tests marked ``campaign`` (thousands of mutations) run only when the marker
expression asks for them: ``python -m pytest tests/attack -m campaign``; every other run,
the README's command included, skips them and runs the default few hundred."""
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))


def _campaign_selected(config) -> bool:
    expr = config.getoption("markexpr") or ""
    return "campaign" in expr and "not campaign" not in expr


def pytest_runtest_setup(item):
    if item.get_closest_marker("campaign") and not _campaign_selected(item.config):
        pytest.skip("campaign: thousands of mutations; run with -m campaign")


@pytest.fixture(scope="session")
def bases(tmp_path_factory):
    import base_files

    return base_files.build(tmp_path_factory.mktemp("attack-bases"))
