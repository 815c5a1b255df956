"""A script run as ``python bench/NAME.py`` puts bench/ first on sys.path, so a file there named like
an installed package (``bench/chess.py`` and python-chess) hides that package from every module the
script imports. No script may take such a name."""

from __future__ import annotations

import importlib.util
import subprocess
import sys

from tests.support import REPO


def test_no_bench_script_hides_an_installed_package():
    names = sorted(p.stem for p in (REPO / "bench").glob("*.py") if p.stem != "__init__")
    probe = ("import importlib.util, sys; "
             "print(' '.join(n for n in sys.argv[1:] if importlib.util.find_spec(n) is not None))")
    # run from a neutral folder, so that bench/ itself is not on the path
    hidden = subprocess.run([sys.executable, "-c", probe, *names], cwd="/", capture_output=True, text=True,
                            check=True).stdout.split()
    assert names and hidden == [], f"bench/ scripts named like installed packages: {hidden}"
    assert importlib.util.find_spec("chess") is not None  # the package the rule was found with is there
