"""Every script of tools/ loads, answers --help and is listed in tools/README.md."""

from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[2] / "tools"
SCRIPTS = sorted(p.stem for p in TOOLS.glob("*.py"))


@pytest.mark.parametrize("name", SCRIPTS)
def test_help(name, load_tool, capsys):
    tool = load_tool(name)
    with pytest.raises(SystemExit) as exit_:
        tool.main(["--help"])
    assert exit_.value.code == 0
    assert "usage:" in capsys.readouterr().out


def test_readme_lists_every_script():
    text = (TOOLS / "README.md").read_text()
    rows = {line.split("|")[1].strip().strip("`") for line in text.splitlines()
            if line.startswith("| `") and line.count("|") > 4}
    assert rows == {f"{name}.py" for name in SCRIPTS}
