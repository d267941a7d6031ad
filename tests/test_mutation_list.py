"""The planted-bug list still plants into the code as it stands (docs/testing.md).

``make mutation`` is too slow for every CI run (about an hour here), so the list could
go stale unseen: a refactor moves a snippet, and the mutant stops planting anything.
``load_mutants`` refuses a snippet that is not found exactly once; this runs it.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_every_planted_bug_finds_its_snippet_and_its_tests() -> None:
    spec = importlib.util.spec_from_file_location("planted", ROOT / "tests" / "mutation" / "planted.py")
    assert spec is not None and spec.loader is not None
    planted = importlib.util.module_from_spec(spec)
    sys.modules["planted"] = planted  # (its dataclasses look their module up)
    spec.loader.exec_module(planted)
    mutants = planted.load_mutants()  # raises SystemExit naming a mutant whose snippet moved
    assert len(mutants) >= 40
    missing = [(m.id, t) for m in mutants for t in m.tests if not (ROOT / t.split("::")[0]).exists()]
    assert missing == []
