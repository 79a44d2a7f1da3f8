"""The README keeps its promises: the Python example runs as written, the set-up commands are
the ones CI runs, and it stays short (the measured figures live in docs/performance.md)."""

from __future__ import annotations

import doctest
import re
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
README = REPO / "README.md"


def test_readme_example_runs():
    result = doctest.testfile(str(README), module_relative=False, report=True,
                              optionflags=doctest.NORMALIZE_WHITESPACE)
    assert result.attempted >= 10
    assert result.failed == 0, f"{result.failed} README example line(s) failed (see stdout)"


def test_readme_starts_with_the_two_commands_ci_runs():
    text = README.read_text(encoding="utf-8")
    first = re.search(r"```bash\n(.*?)```", text, flags=re.S)
    assert first is not None
    assert text.index(first.group(0)) < text.index("## "), "the commands come first"
    commands = first.group(1).strip().splitlines()
    assert commands == ["pip install . && camnoise demo", 'pip install ".[test]" && pytest']
    ci = (REPO / ".ci" / "run").read_text(encoding="utf-8")
    assert re.search(r'^pip install "\.\[test\]" && pytest\b', ci, flags=re.M), (
        ".ci/run no longer runs the README's test command"
    )


def test_readme_is_short():
    assert len(README.read_text(encoding="utf-8").splitlines()) <= 150
