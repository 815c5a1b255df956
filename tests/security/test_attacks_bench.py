"""bench/attacks.py, its fast rows: it runs `pihr serve` per row, checks the fixed behaviour and
writes its verdicts to the JSON (the timing rows are for the full run, not for a test)."""

from __future__ import annotations

import json
import subprocess
import sys

from tests.support import REPO


def test_the_fast_rows_of_the_attack_bench_run_and_meet_their_goals(tmp_path):
    out = tmp_path / "attacks.json"
    p = subprocess.run([sys.executable, "-m", "pihr.bench.attacks", "--quick", "--rows", "4,5,9", "--json", str(out)],
                       cwd=REPO, capture_output=True, text=True, timeout=300, check=False)
    doc = json.loads(out.read_text())
    assert p.returncode == 0, p.stdout + p.stderr
    assert sorted(doc["rows"]) == ["4", "5", "9"] and doc["summary"]["not_met"] == []
    for n, row in doc["rows"].items():
        assert row["met"] and row["checks"] and all(c["met"] for c in row["checks"]), (n, row["checks"])
        assert f"row {n}: " in p.stdout
    four, five, nine = doc["rows"]["4"], doc["rows"]["5"], doc["rows"]["9"]
    assert set(four["without_token"]) == {"401"} and four["with_token"] == 200
    assert five["statuses"]["ws_evil_origin"] == "403" and five["statuses"]["health_evil_host"] == 400
    assert set(nine["running"]["modes"].values()) == {"0o600"} and nine["running"]["tokens_found"] == []
