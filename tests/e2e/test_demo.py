"""`pihr demo` (what `make demo` runs): server and two bots playing chess over loopback WebSockets."""

from __future__ import annotations

import json
import re

from pihr.server.cli import main
from pihr.server.engine import EngineSettings
from pihr.server.scenes.scene_file import load_scene
from pihr.server.scenes.shipped import shipped_scenes
from pihr.server.study.simulator import RunConfig, run_one


def test_the_demo_plays_the_chess_game_over_the_wire_as_the_simulator(tmp_path, capsys):
    out_json = tmp_path / "demo.json"
    code = main(["demo", "--speed", "80", "--rate", "30", "--db", str(tmp_path / "demo.db"), "--json", str(out_json)])
    out = capsys.readouterr().out
    assert code == 0, out
    spec = load_scene(shipped_scenes()["chess"])
    lines = [ln for ln in out.splitlines() if re.match(r"\s+move\s+\d+/\d+", ln)]
    assert len(lines) == len(spec.script) == 34  # a live line per move
    resets = [re.search(r"resets pick (\d) place (\d)\s+\(total\s+(\d+)\)", ln).groups() for ln in lines]
    running = 0
    for pick, place, total in resets:  # the move's own pick and place resets, and the total of the lines so far
        running += int(pick) + int(place)
        assert int(total) == running
    assert re.search(r"same decisions as `pihr simulate` on this scene, method and seed: yes", out)
    assert "Reset rate" in out and "Per user" in out
    doc = json.loads(out_json.read_text())
    wire, sim = doc["runs"][0], doc["runs"][1]
    direct = run_one(spec, RunConfig("pihr", "weighted", settings=EngineSettings(reset_aware=True)), 0)  # the default
    assert wire["decisions"] == direct["decisions"] == sim["decisions"]
    assert wire["resets"] == direct["resets"] == running  # the last line's total is the session's
    assert "Cohen d" not in out  # one session: nothing compared, no empty columns
    assert (tmp_path / "demo.db").exists()
