"""The extras: a command that needs one it lacks says in one line what to install."""

from __future__ import annotations

import importlib.util
import tomllib

import pytest

from pihr.server import extras
from pihr.server.cli import main
from tests.support import REPO


def test_the_extras_module_and_pyproject_agree():
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    optional = project["optional-dependencies"]
    core = " ".join(project["dependencies"])
    for extra, modules in extras.EXTRAS.items():
        assert extra in optional
        for m in modules:
            assert m not in core, f"{m} belongs to the {extra} extra, not the core"
            assert any(req.startswith(m) for req in optional[extra])
    assert any("tracker" in r and "study" in r for r in optional["dev"])  # dev sets up a full checkout


def test_report_without_the_study_extra_says_what_to_install(monkeypatch, tmp_path, capsys):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "pingouin" else real(name, *a))
    with pytest.raises(SystemExit) as e:
        main(["report", str(tmp_path / "none.json"), "--out", str(tmp_path / "r")])
    message = str(e.value)
    assert "\n" not in message and "pip install 'pihr[study]'" in message and "pingouin" in message
    assert not (tmp_path / "r").exists()  # refused before any work


def test_nothing_is_said_when_the_extra_is_there():
    if extras.missing("study"):
        pytest.skip("the study extra is not installed here")
    extras.require("study", "report")  # returns quietly
