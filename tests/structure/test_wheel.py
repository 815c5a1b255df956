"""The wheel built from the checkout: everything under the one ``pihr`` namespace (no top-level
``server``, ``clients`` or ``protocol`` to clash with other distributions), the shipped scenes,
the view page and the schema as package data, and every command registered."""

from __future__ import annotations

import shutil
import subprocess
import sys
import zipfile

import pytest

from tests.support import REPO

SOURCES = ("pyproject.toml", "README.md", "server", "clients", "protocol", "config", "bench", "demo")


@pytest.fixture(scope="module")
def wheel(tmp_path_factory):
    """A wheel built from a copy of the checkout (the build writes beside its sources)."""
    src = tmp_path_factory.mktemp("src")
    for name in SOURCES:
        if (REPO / name).is_dir():
            shutil.copytree(REPO / name, src / name, ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))
        else:
            shutil.copy(REPO / name, src / name)
    out = tmp_path_factory.mktemp("wheel")
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--quiet",
                    "-w", str(out), str(src)], check=True, timeout=300, capture_output=True)
    (path,) = out.glob("pihr-*.whl")
    with zipfile.ZipFile(path) as z:
        yield {n: z for n in z.namelist()}, z.read(next(n for n in z.namelist() if n.endswith("entry_points.txt")))


def test_everything_is_under_the_pihr_namespace(wheel):
    names, _ = wheel
    tops = {n.split("/")[0] for n in names}
    assert tops == {"pihr", next(t for t in tops if t.endswith(".dist-info"))}, tops
    assert not any(n.startswith(("server/", "clients/", "protocol/")) for n in names)
    assert "pihr/__init__.py" not in names  # a namespace: other distributions may add to it


def test_the_package_data_is_in_it(wheel):
    names, _ = wheel
    for scene in (REPO / "config" / "scenes").glob("*.toml"):
        assert f"pihr/config/scenes/{scene.name}" in names
    assert "pihr/server/net/static/view.html" in names
    assert {f"pihr/protocol/schema/{p.name}" for p in (REPO / "protocol" / "schema").glob("*.json")} <= set(names)
    assert not any("/unity/" in n for n in names)  # the Unity package is not Python's


def test_every_command_is_registered(wheel):
    _, entry_points = wheel
    text = entry_points.decode()
    assert "pihr = pihr.server.cli:main" in text
    commands = text.split("[pihr.commands]")[1].split("[")[0]
    assert {line.split("=")[0].strip() for line in commands.splitlines() if "=" in line} == \
        {"simulate", "serve", "demo", "track", "calibrate", "bench", "export", "report", "cert"}
