"""The layering, read from the source: what each folder may import, so that a reader can trust
the path. Sans-I/O folders (engine, session, sync, protocol) import no socket, file, thread or
clock machinery; the engine only numpy and scipy of the third-party world; the protocol nothing of
ours; clients only the protocol; no server module a client module."""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

from tests.support import REPO

FOLDERS = {"server": "pihr.server", "clients": "pihr.clients", "protocol": "pihr.protocol",
           "bench": "pihr.bench", "demo": "pihr.demo", "config": "pihr.config"}
IO = {"asyncio", "socket", "sqlite3", "threading", "subprocess", "fastapi", "uvicorn", "websockets",
      "concurrent", "multiprocessing", "urllib", "http", "selectors", "ssl", "openvr"}
"""Modules that do I/O or run things concurrently: none of them in a sans-I/O folder."""


def modules() -> dict[str, Path]:
    """Installed name → file of every module of the project's packages."""
    found = {}
    for folder, name in FOLDERS.items():
        for path in sorted((REPO / folder).rglob("*.py")):
            rel = path.relative_to(REPO / folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            found[".".join([name, *parts])] = path
    return found


def imports(path: Path, name: str) -> set[str]:
    """Every module ``path`` imports, anywhere in it (function-level imports count), absolute."""
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[:len(package.split(".")) - node.level + 1]
                out.add(".".join(base + ([node.module] if node.module else [])))
            else:
                out.add(node.module)
    return out


MODULES = modules()


def within(prefix: str) -> dict[str, set[str]]:
    return {m: imports(p, m) for m, p in MODULES.items() if m == prefix or m.startswith(prefix + ".")}


def top(name: str) -> str:
    return name.split(".")[0]


def test_every_module_is_found():
    assert "pihr.server.engine.planners" in MODULES and "pihr.server.sync.manager" in MODULES
    assert "pihr.clients.bot" in MODULES and "pihr.protocol.messages" in MODULES


@pytest.mark.parametrize("layer", ["pihr.server.engine", "pihr.server.session", "pihr.server.sync", "pihr.protocol"])
def test_a_sans_io_folder_imports_nothing_that_does_io(layer):
    bad = {m: sorted(i for i in imps if top(i) in IO) for m, imps in within(layer).items()}
    assert not {m: i for m, i in bad.items() if i}, bad


OPTIONAL = {"pihr.server.engine.kernels": {"numba"}}
"""The engine's optional imports: each only in its module, inside a function, guarded by ``except
ImportError`` (the ``fast`` extra's kernels; the numpy path runs without them)."""


def guarded_imports(path: Path) -> set[str]:
    """The top-level names of the modules ``path`` imports lazily and guarded: in a function, in the
    body of a ``try`` that catches ImportError."""
    out = set()
    for fn in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if not isinstance(fn, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        for node in ast.walk(fn):
            if not (isinstance(node, ast.Try) and any(
                    isinstance(h.type, ast.Name) and h.type.id in ("ImportError", "ModuleNotFoundError")
                    for h in node.handlers)):
                continue
            for stmt in node.body:
                if isinstance(stmt, ast.Import):
                    out |= {top(a.name) for a in stmt.names}
                elif isinstance(stmt, ast.ImportFrom) and not stmt.level:
                    out.add(top(stmt.module))
    return out


def engine_import_violations(modules: dict[str, Path]) -> dict[str, list[str]]:
    """Per engine module, what it imports beyond the standard library, numpy, scipy and the engine,
    its lazily guarded optional imports (``OPTIONAL``) excepted."""
    allowed = set(sys.stdlib_module_names) | {"numpy", "scipy"}
    bad = {}
    for m, path in modules.items():
        ok = OPTIONAL.get(m, set()) & guarded_imports(path)
        found = sorted(i for i in imports(path, m)
                       if not (top(i) in allowed or top(i) in ok or i.startswith("pihr.server.engine")))
        if found:
            bad[m] = found
    return bad


def test_the_engine_imports_numpy_scipy_and_itself_only():
    engine = {m: p for m, p in MODULES.items() if m.startswith("pihr.server.engine")}
    assert "pihr.server.engine.kernels" in engine
    bad = engine_import_violations(engine)
    assert not bad, bad


@pytest.mark.parametrize("source, bad", [
    ("import numba\n", ["numba"]),  # at the top: not lazy
    ("def f():\n    import numba\n", ["numba"]),  # lazy, not guarded
    ("def f():\n    try:\n        import numba\n    except ValueError:\n        pass\n", ["numba"]),
    ("def f():\n    try:\n        import numba\n    except ImportError:\n        return None\n", []),
    ("def f():\n    try:\n        import pandas\n    except ImportError:\n        return None\n", ["pandas"]),
    ("import numpy\nimport scipy.optimize\n", []),
])
def test_the_engine_check_allows_numba_only_lazily_guarded_in_the_kernels(tmp_path, source, bad):
    path = tmp_path / "mod.py"
    path.write_text(source)
    assert engine_import_violations({"pihr.server.engine.kernels": path}).get("pihr.server.engine.kernels", []) == bad
    # anywhere else in the engine, numba is not allowed at all
    other = engine_import_violations({"pihr.server.engine.planners": path}).get("pihr.server.engine.planners", [])
    assert other == sorted(set(bad) | ({"numba"} if "numba" in source else set()))


def test_the_protocol_imports_nothing_of_ours():
    bad = {m: sorted(i for i in imps if top(i) == "pihr" and not i.startswith("pihr.protocol"))
           for m, imps in within("pihr.protocol").items()}
    assert not {m: i for m, i in bad.items() if i}, bad


def test_clients_import_the_protocol_only():
    bad = {m: sorted(i for i in imps if top(i) == "pihr" and not i.startswith(("pihr.protocol", "pihr.clients")))
           for m, imps in within("pihr.clients").items()}
    assert not {m: i for m, i in bad.items() if i}, bad


def test_no_server_module_imports_a_client_module():
    bad = {m: sorted(i for i in imps if i.startswith("pihr.clients")) for m, imps in within("pihr.server").items()}
    assert not {m: i for m, i in bad.items() if i}, bad


def test_nothing_imports_the_old_top_level_names():
    old = {"server", "clients", "protocol"}
    files = {**MODULES, **{str(p.relative_to(REPO)): p for p in (REPO / "tests").rglob("*.py")}}
    bad = {m: sorted(i for i in imports(p, m) if top(i) in old) for m, p in files.items()}
    assert not {m: i for m, i in bad.items() if i}, bad


def test_the_app_takes_frames_only_through_receive():
    """One receive path: the socket edge hands every frame to ``SyncManager.receive``."""
    tree = ast.parse((REPO / "server" / "net" / "app.py").read_text(encoding="utf-8"))
    calls = {n.func.attr for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
             and isinstance(n.func.value, ast.Name) and n.func.value.id == "sync"}
    assert "receive" in calls
    # besides frames: a connection's opening (admission, and when it may be read), its hello
    # deadline and its end; and the decisions made apart coming back (complete, abandon, resume)
    assert calls <= {"receive", "connect", "pace", "hello_deadline", "disconnect", "state", "metrics",
                     "plan_apart", "complete", "abandon", "resume"}, calls


def test_every_package_folder_is_in_pyproject():
    import tomllib

    setup = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(setup["packages"])
    folders = {d: n for n, d in setup["package-dir"].items()}
    found = set()
    for folder, name in folders.items():
        for init in (REPO / folder).rglob("__init__.py"):
            found.add(".".join([name, *init.parent.relative_to(REPO / folder).parts]))
    assert listed == found, f"missing {sorted(found - listed)}, stale {sorted(listed - found)}"
