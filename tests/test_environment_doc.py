"""docs/environment.md says, for every rule constant, what the paper gives and what we chose."""

import re
from pathlib import Path

import pytest

from envs.config import ScenarioConfig

pytestmark = pytest.mark.in_process

DOC = Path(__file__).resolve().parents[1] / "docs" / "environment.md"
# Documented in their own sections, each saying it is ours (the paper has no such choice).
IN_PROSE = {"rewards", "blue_rewards", "action_mode", "slot_order"}


def paper_table_fields(text: str) -> dict[str, str]:
    """Field name -> its 'paper' cell, from every table whose header has a paper column."""
    found: dict[str, str] = {}
    paper_col = None
    for line in text.splitlines():
        if not line.startswith("|"):
            paper_col = None
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if "paper" in cells:
            paper_col = cells.index("paper")
        elif paper_col is not None and not set(line) <= set("|- "):
            for name in re.findall(r"`(\w+)`", cells[0]):
                found[name] = cells[paper_col]
    return found


def test_every_scenario_field_has_a_row_saying_what_the_paper_gives():
    rows = paper_table_fields(DOC.read_text(encoding="utf-8"))
    fields = set(ScenarioConfig.model_fields) - IN_PROSE
    assert fields <= set(rows), sorted(fields - set(rows))
    assert all(rows[f] for f in fields), [f for f in fields if not rows[f]]
    # The paper's own values are quoted where it gives them.
    assert "30 deg" in rows["max_roll"] and "Max step 100" in rows["max_steps"]
    assert rows["p_hit"].startswith("nothing")
