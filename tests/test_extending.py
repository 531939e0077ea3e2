"""docs/extending.md's new-fruit example runs as written."""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def test_the_new_fruit_example_picks_a_blueberry(tmp_path: Path, monkeypatch) -> None:
    text = DOC.read_text()
    toml, python = (re.search(f"```{lang}\n(.*?)```", text, re.S)[1] for lang in ("toml", "python"))
    bundled = resources.files("dexfruit.sim").joinpath("assets/fruits.toml").read_text()
    (tmp_path / "my_fruits.toml").write_text(bundled + "\n" + toml)
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(python, str(DOC), "exec"), namespace)  # noqa: S102 - the doc's own example
    info = namespace["info"]
    assert info["is_success"], "the expert should pick the documented blueberry"
    assert info["bruise_fraction"] == pytest.approx(0.0, abs=0.01)
