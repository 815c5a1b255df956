"""`pihr export` and `pihr report` on crafted files (issue 16, item 8): a session log or a simulator
JSON is untrusted input. Each test crafts one and checks that it is refused with a one-line error
naming the file (and table and row, or JSON path), exit 2, no traceback; or, for cells a
spreadsheet would run, that they are escaped in every CSV they appear in."""

from __future__ import annotations

import csv
import json
import sqlite3
from pathlib import Path

import pytest

from pihr.server.cli import main
from pihr.server.store.eventlog import EventLog
from pihr.server.study import export as export_mod

STATS = {"moves": 2, "redirections": 4, "resets": 1, "post_reset_over": 0, "hand_distance": 3.5,
         "first_t": 0.5, "last_t": 9.0}
EVIL = '=HYPERLINK("http://evil.example/?x","click")'
EVIL_USER = "@cmd|' /C calc'!A0"


def _log(path: Path, user: str = "u1", event: dict | None = None) -> Path:
    """A small, valid session log written by the server's own EventLog."""
    log = EventLog(path)
    log.set_meta({"scene": "crafted", "method": "pihr", "strategy": "equivalent", "mode": "script",
                  "tokens": '{"u1":"secret"}'})
    log.pose(0.25, user, 1, (-0.5, 0.25, 0.75))
    log.commit(1.0, [(user, "join", {"user": user}),
                     (user, "plan", event or {"phase": "pick", "object": "o1", "prop": "p1", "reset": False,
                                              "physical_target": [-0.5, 0.1], "virtual_target": [0.2, -0.3]})],
               state={"users": {user: {"stats": STATS}}},
               interactions=[{"user": user, "move": 0, "phase": "pick", "object": "o1", "prop": "p1",
                              "needs_reset": False, "theta": -1.5, "gain": 1.1, "decision_ms": 0.2}])
    log.close()
    return path


def _edit(path: Path, *sql: str, params: tuple = ()) -> Path:
    db = sqlite3.connect(path)
    for i, s in enumerate(sql):
        db.execute(s, params if i == len(sql) - 1 else ())
    db.commit()
    db.close()
    return path


def _run(capsys, *argv: str) -> tuple[int, str]:
    capsys.readouterr()
    rc = main(list(argv))
    err = capsys.readouterr().err
    return rc, err


def _refused(capsys, tmp_path: Path, path: Path, *expect: str, commands=("export", "report")) -> None:
    """Both commands exit 2 with one line naming the file and saying what, and write no CSV."""
    for cmd in commands:
        out = tmp_path / f"out-{cmd}"
        rc, err = _run(capsys, cmd, str(path), "--out", str(out))
        assert rc == 2, err
        assert "Traceback" not in err and len(err.strip().splitlines()) == 1, err
        assert str(path) in err, err
        for e in expect:
            assert e in err, err
        assert not list(out.glob("*.csv")) if out.exists() else True


def _rows(path: Path) -> list[list[str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.reader(f))


def test_the_crafted_log_itself_is_accepted(tmp_path, capsys):
    """The base of every crafted file below exports and reports: what is refused is the craft."""
    db = _log(tmp_path / "ok.db")
    assert _run(capsys, "export", str(db), "--out", str(tmp_path / "e"))[0] == 0
    assert _run(capsys, "report", str(db), "--out", str(tmp_path / "r"))[0] == 0


@pytest.mark.parametrize("craft,what", [
    (["CREATE VIEW v AS SELECT * FROM poses"], "view v"),
    (["CREATE TRIGGER tr AFTER INSERT ON events BEGIN DELETE FROM poses; END"], "trigger tr"),
    (["DROP TABLE poses",
      ("CREATE TABLE poses (id INTEGER PRIMARY KEY AUTOINCREMENT, t REAL NOT NULL, user TEXT NOT NULL, "
       "seq INTEGER NOT NULL, x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL, "
       "pad TEXT GENERATED ALWAYS AS (printf('%.*c', 1000000, 'x')) VIRTUAL)")], "generated column pad"),
    (["ALTER TABLE events ADD COLUMN big TEXT GENERATED ALWAYS AS (zeroblob(100000000)) VIRTUAL"],
     "generated column big"),
    (["CREATE TABLE extra (a)"], "extra table extra"),
    (["DROP TABLE state"], "missing table state"),
    (["ALTER TABLE meta ADD COLUMN note TEXT"], "table meta has other columns"),
    (["CREATE INDEX poses_x ON poses(x)"], "schema differs: index poses_x"),
])
def test_a_log_whose_schema_is_not_ours_is_refused(tmp_path, capsys, craft, what):
    db = _edit(_log(tmp_path / "crafted.db"), *craft)
    _refused(capsys, tmp_path, db, "not a pihr session log", what)


def test_a_file_that_is_not_sqlite_or_is_cut_short_is_refused(tmp_path, capsys):
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"SQLite format 3\x00" + b"\xff" * 200)
    _refused(capsys, tmp_path, junk, "not a pihr session log")
    cut = _log(tmp_path / "cut.db")
    data = cut.read_bytes()
    cut.write_bytes(data[:len(data) // 2])
    _refused(capsys, tmp_path, cut)


def test_a_huge_data_cell_or_user_id_is_refused_naming_table_and_row(tmp_path, capsys):
    db = _log(tmp_path / "big.db")
    big = json.dumps({"phase": "pick", "pad": "x" * (export_mod.DATA_MAX_BYTES + 1)})
    _edit(db, "UPDATE events SET data = ? WHERE id = 2", params=(big,))
    _refused(capsys, tmp_path, db, "events row 2: data is over 262144 bytes", commands=("export",))
    db2 = _edit(_log(tmp_path / "user.db"), "UPDATE poses SET user = ? WHERE id = 1", params=("u" * 5000,))
    _refused(capsys, tmp_path, db2, "poses row 1: user is over 1024 bytes", commands=("export",))
    db3 = _edit(_log(tmp_path / "meta.db"), "UPDATE meta SET value = ? WHERE key = 'method'",
                params=("m" * (export_mod.DATA_MAX_BYTES + 1),))
    _refused(capsys, tmp_path, db3, "meta row 'method': value is over")


def test_the_csv_written_is_bounded_by_the_log_s_size(tmp_path, capsys, monkeypatch):
    """A log whose CSV would outgrow the bound is refused and leaves no partial file."""
    db = _log(tmp_path / "ok.db")
    monkeypatch.setattr(export_mod, "OUTPUT_FACTOR", 0)
    monkeypatch.setattr(export_mod, "OUTPUT_SLACK", 500)
    _refused(capsys, tmp_path, db, "would exceed 500 characters", commands=("export",))
    # rows × columns beyond what the file's bytes can hold is a lying file
    monkeypatch.setattr(export_mod, "_input_size", lambda path: 3)
    _refused(capsys, tmp_path, db, "cells cannot be stored in 3 bytes")


@pytest.mark.parametrize("table,sql,params,expect,commands", [
    ("events", "UPDATE events SET data = ? WHERE id = 2", ('{"phase": "pick", "obj',),
     "events row 2: data is not JSON", ("export",)),
    ("events", "UPDATE events SET data = ? WHERE id = 2", ("[1, 2]",),
     "events row 2: data is a JSON list, not an object", ("export",)),
    ("events", "UPDATE events SET data = ? WHERE id = 2", ("[" * 100_000,),
     "events row 2: data is not JSON", ("export",)),
    ("events", "UPDATE events SET t = ? WHERE id = 1", ("soon",), "events row 1: t is str", ("export",)),
    ("interactions", "UPDATE interactions SET data = ? WHERE id = 1", ("nope",),
     "interactions row 1: data is not JSON", ("export",)),
    ("poses", "UPDATE poses SET x = ? WHERE id = 1", (b"\x00\x01",), "poses row 1: x is bytes", ("export",)),
    ("state", "UPDATE state SET data = ? WHERE id = 1", ("{",), "state row 1: data is not JSON",
     ("export", "report")),
    ("state", "UPDATE state SET data = ? WHERE id = 1", ('{"users": []}',),
     "state row 1: users is a JSON list", ("export", "report")),
    ("state", "UPDATE state SET data = ? WHERE id = 1", ('{"users": {"u1": {"stats": {"moves": "x"}}}}',),
     "state row 1: users.u1.stats.moves is \"x\", not an integer", ("export", "report")),
    ("state", "UPDATE state SET data = ? WHERE id = 1", ('{"users": {"u1": 5}}',),
     "state row 1: users.u1: not an object", ("export", "report")),
    ("meta", "UPDATE meta SET value = ? WHERE key = 'method'", (b"pihr",), "meta row 'method': value is bytes",
     ("export", "report")),
])
def test_a_malformed_row_is_a_clear_error_naming_table_and_row(tmp_path, capsys, table, sql, params, expect,
                                                               commands):
    db = _edit(_log(tmp_path / f"bad-{table}.db"), sql, params=params)
    _refused(capsys, tmp_path, db, expect, commands=commands)


def test_formula_cells_are_escaped_in_every_csv_and_numbers_stay_numbers(tmp_path, capsys):
    db = _log(tmp_path / "evil.db", user=EVIL_USER,
              event={"phase": "pick", "object": EVIL, "prop": "+1+1", "physical_target": [-0.5, "-2+3"]})
    _edit(db, "UPDATE meta SET value = ? WHERE key = 'scene'", params=("\t=1+1",))
    out = tmp_path / "out"
    assert _run(capsys, "export", str(db), "--out", str(out))[0] == 0
    seen = {}
    for name in ("events.csv", "interactions.csv", "poses.csv", "users.csv", "meta.csv"):
        rows = _rows(out / name)
        header, body = rows[0], rows[1:]
        for row in body:
            for col, v in zip(header, row):
                if col == "data":  # the JSON text starts with '{': nothing to run
                    assert v.startswith("{")
                    continue
                if v[:1] in ("=", "+", "@", "\t", "\r") or (v.startswith("-") and not _is_number(v)):
                    pytest.fail(f"{name} {col}: {v!r} is not escaped")
                if EVIL_USER in v:
                    assert v == "'" + EVIL_USER
                    seen.setdefault(name, set()).add(col)
    # the user id is in every file that names users, escaped each time
    assert seen == {"events.csv": {"user"}, "interactions.csv": {"user"}, "poses.csv": {"user"},
                    "users.csv": {"user"}}
    events = _rows(out / "events.csv")
    col = {c: i for i, c in enumerate(events[0])}
    plan = events[2]
    assert plan[col["object"]] == "'" + EVIL and plan[col["prop"]] == "'+1+1"
    assert plan[col["physical_x"]] == "-0.5" and plan[col["physical_y"]] == "'-2+3"  # a number; a string
    assert json.loads(plan[col["data"]])["object"] == EVIL  # the JSON is the log's, as it is
    pose = _rows(out / "poses.csv")[1]
    assert pose[4:] == ["-0.5", "0.25", "0.75"]
    inter = _rows(out / "interactions.csv")
    assert inter[1][inter[0].index("theta_deg")] == "-1.5"
    assert ["scene", "'\t=1+1"] in _rows(out / "meta.csv")


def _is_number(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True


def test_report_escapes_formula_condition_names(tmp_path, capsys):
    runs = [{"method": m, "seed": s, "reset_rate": 0.1 * s + (m == "a"), "hand_distance_per_move_m": 1.0 + s}
            for m in (EVIL, "a|b") for s in range(3)]
    path = tmp_path / "evil.json"
    path.write_text(json.dumps({"runs": runs}))
    assert _run(capsys, "report", str(path), "--out", str(tmp_path / "o"))[0] == 0
    for name in ("summary.csv", "pairs.csv"):
        cells = [v for row in _rows(tmp_path / "o" / name)[1:] for v in row]
        assert "'" + EVIL in cells and EVIL not in cells
    md = (tmp_path / "o" / "report.md").read_text()
    assert "| a\\|b |" in md  # a '|' in a name does not split the table's cell


def _sim(tmp_path: Path, text: str) -> Path:
    p = tmp_path / "sim.json"
    p.write_text(text)
    return p


RUN = {"method": "pihr", "seed": 1, "reset_rate": 0.3, "hand_distance_per_move_m": 2.0, "completion_time_s": 9.0}


@pytest.mark.parametrize("text,expect", [
    (json.dumps({"runs": [{k: v for k, v in RUN.items() if k != "seed"}]}), "runs[0]: no 'seed'"),
    (json.dumps({"runs": [{k: v for k, v in RUN.items() if k != "method"}]}), "runs[0]: no 'method'"),
    (json.dumps({"runs": {"0": RUN}}), "no 'runs' list"),
    (json.dumps({"runs": [RUN, "pihr"]}), "runs[1]: a JSON str, not an object"),
    (json.dumps({"runs": [{**RUN, "reset_rate": "high"}]}), 'runs[0].reset_rate: "high" is not a finite number'),
    (json.dumps({"runs": [{**RUN, "reset_rate": True}]}), "runs[0].reset_rate: true is not a finite number"),
    (json.dumps({"runs": [{**RUN, "seed": [1]}]}), "runs[0].seed: not an integer or a name"),
    (json.dumps({"runs": [{**RUN, "method": 3}]}), "runs[0].method: not a name"),
    (json.dumps({"runs": [{**RUN, "users": {"u1": {"reset_rate": None}}}]}),
     "runs[0].users.u1.reset_rate: null is not a finite number"),
    (json.dumps({"runs": [{**RUN, "users": ["u1"]}]}), "runs[0].users: not an object"),
    ('{"runs": [{"method": "pihr", "seed": 1, "reset_rate": NaN}]}', "runs[0].reset_rate: NaN is not a finite"),
    ("this is not JSON", "not a pihr JSON file"),
    (json.dumps({"runs": [RUN, RUN]})[:25], "not a pihr JSON file"),
    ("[" * 200_000, "not a pihr JSON file"),
    (json.dumps({"runs": [{**RUN, "method": f"m{i}"} for i in range(40)]}), "40 conditions: at most 32"),
])
def test_a_malformed_simulate_json_is_a_clear_error(tmp_path, capsys, text, expect):
    path = _sim(tmp_path, text)
    rc, err = _run(capsys, "report", str(path), "--out", str(tmp_path / "o"))
    assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    assert str(path) in err or "conditions" in err, err
    assert expect in err, err


def test_a_binary_file_given_as_json_is_a_clear_error(tmp_path, capsys):
    path = tmp_path / "bin.json"
    path.write_bytes(b"\xff\xfe\x00garbage")
    rc, err = _run(capsys, "report", str(path), "--out", str(tmp_path / "o"))
    assert rc == 2 and "Traceback" not in err and f"{path}: not a pihr JSON file" in err


@pytest.fixture(scope="module")
def demo_db(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("demo")
    assert main(["demo", "--speed", "80", "--rate", "30", "--db", str(d / "demo.db")]) == 0
    return d / "demo.db"


def test_a_real_log_exports_its_cells_as_they_are(demo_db, tmp_path, capsys):
    """The checks refuse nothing of the server's own log, and change none of its cells."""
    out = tmp_path / "out"
    assert _run(capsys, "export", str(demo_db), "--out", str(out))[0] == 0
    db = sqlite3.connect(demo_db)
    poses = [[str(v) for v in r] for r in db.execute("SELECT id, t, user, seq, x, y, z FROM poses ORDER BY id")]
    assert _rows(out / "poses.csv")[1:] == poses and poses
    events = _rows(out / "events.csv")
    assert [r[-1] for r in events[1:]] == [r[0] for r in db.execute("SELECT data FROM events ORDER BY id")]
    assert not any(v.startswith("'") for r in events[1:] for v in r[:-1])  # nothing of the server's escaped
    assert _run(capsys, "report", str(demo_db), "--out", str(tmp_path / "r"))[0] == 0


def test_a_metric_only_some_runs_have_is_left_out_and_named(tmp_path, capsys):
    runs = [{"method": m, "seed": s, "hand_distance_per_move_m": s + (m == "a") + 0.1 * s * s * (m == "b"),
             **({"reset_rate": 0.1 * s} if s else {})} for m in "abc" for s in range(3)]
    path = _sim(tmp_path, json.dumps({"runs": runs}))
    rc, err = _run(capsys, "report", str(path), "--out", str(tmp_path / "o"))
    assert rc == 0, err
    md = (tmp_path / "o" / "report.md").read_text()
    assert "Left out, as not every run has them: reset_rate." in md and "## Reset rate" not in md
    assert "## Hand distance per move (m)" in md


def test_two_subjects_of_three_conditions_report_without_an_anova(tmp_path, capsys):
    """Mauchly's test divides by zero there: the report goes on without the ANOVA."""
    runs = [{"method": m, "seed": s, "hand_distance_per_move_m": s + (m == "a") + 0.1 * s * s * (m == "b")}
            for m in "abc" for s in range(2)]
    rc, err = _run(capsys, "report", str(_sim(tmp_path, json.dumps({"runs": runs}))), "--out", str(tmp_path / "o"))
    assert rc == 0 and "Traceback" not in err, err
    assert "ANOVA" not in (tmp_path / "o" / "report.md").read_text()
