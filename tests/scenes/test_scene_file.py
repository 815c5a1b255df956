"""Scene files (TOML → SceneSpec): a valid scene round-trips, every bad file is refused with
``FILE: KEY: PROBLEM`` (never a traceback), and ``pihr simulate --scene BAD`` exits 2."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest
import tomli_w

from pihr.server.cli import main
from pihr.server.engine import PRESETS, Table
from pihr.server.scenes.scenario import generate
from pihr.server.scenes.scene_file import SceneFileError, dump_scene, load_scene, parse_scene, scene_to_dict
from tests.support import REPO

GOOD = """\
name = "tiny"

[table]
size = [2.0, 2.0]

[thresholds]
preset = "T2"

[[users]]
id = "u1"
reset_point = [1.95, 0.05]
rest_point = [1.0, 0.2]
hand = [1.9, 0.1]

[[users]]
id = "u2"
reset_point = [0.05, 1.95]
token = "secret-token-u2-0123"

[[props]]
id = "R1"
position = [0.5, 0.5]
size = 0.12

[[props]]
id = "R2"
position = [1.5, 1.5]

[[objects]]
id = "V1"
position = [0.3, 0.4]
owner = "u1"

[[objects]]
id = "V2"
position = [1.3, 1.4]
owner = "u2"

[[objects]]
id = "V3"
position = [1.0, 1.0]

[[script]]
user = "u1"
object = "V1"
target = [1.2, 0.8]

[[script]]
user = "u2"
object = "V2"
target = [0.8, 1.2]
captures = "V3"
"""


def good() -> dict:
    return tomllib.loads(GOOD)


def write(tmp_path: Path, data: dict | str, name: str = "scene.toml") -> Path:
    path = tmp_path / name
    path.write_text(data if isinstance(data, str) else tomli_w.dumps(data), encoding="utf-8")
    return path


def refused(path: Path) -> list[str]:
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    msg = str(info.value)
    lines = msg.splitlines()
    assert lines, "an empty error message"
    for line in lines:
        assert line.startswith(f"{path}: "), f"line does not name the file: {line!r}"
    assert "Traceback" not in msg
    return lines


def assert_refused(path: Path, key: str, *problem: str) -> str:
    """The message has a line ``PATH: KEY: …`` containing every fragment of ``problem``."""
    lines = refused(path)
    hits = [ln for ln in lines if ln.startswith(f"{path}: {key}: ")]
    assert hits, f"no line for key {key!r} in {lines}"
    assert any(all(p.lower() in ln.lower() for p in problem) for ln in hits), \
        f"no line for {key!r} says {problem}: {hits}"
    return "\n".join(lines)


# --- valid scenes -----------------------------------------------------------------------------

def test_good_file_loads_with_every_field(tmp_path):
    spec = load_scene(write(tmp_path, GOOD))
    assert spec.name == "tiny"
    assert spec.table == Table(size=(2.0, 2.0))
    assert spec.thresholds == PRESETS["T2"]
    u1, u2 = spec.users
    assert (u1.id, u1.reset_point, u1.rest_point, u1.hand) == ("u1", (1.95, 0.05), (1.0, 0.2), (1.9, 0.1))
    assert u1.start_hand == (1.9, 0.1)
    assert (u2.rest_point, u2.hand, u2.token) == (None, None, "secret-token-u2-0123")
    assert u2.start_hand == u2.reset_point  # no hand given: the hand starts at the reset point
    assert [(p.id, p.position, p.size) for p in spec.props] == [("R1", (0.5, 0.5), 0.12), ("R2", (1.5, 1.5), None)]
    assert [(o.id, o.owner) for o in spec.objects] == [("V1", "u1"), ("V2", "u2"), ("V3", None)]
    assert [(m.user, m.object, m.target) for m in spec.script] == [("u1", "V1", (1.2, 0.8)), ("u2", "V2", (0.8, 1.2))]
    assert spec.captures == ((1, "V3"),)
    scene = spec.engine_scene()
    assert scene.prop_sizes.tolist() == [0.12, 0.10]


def test_defaults_table_thresholds_and_script(tmp_path):
    d = good()
    del d["table"], d["thresholds"], d["script"]
    spec = load_scene(write(tmp_path, d))
    assert spec.table.size == (2.0, 2.0)
    assert spec.thresholds == PRESETS["T2"]
    assert spec.script == () and spec.captures == ()


def test_good_file_round_trips(tmp_path):
    spec = load_scene(write(tmp_path, GOOD))
    text = dump_scene(spec)
    assert parse_scene(tomllib.loads(text)) == spec
    again = load_scene(write(tmp_path, text, "again.toml"))
    assert again == spec
    assert dump_scene(again) == text


def test_custom_thresholds_round_trip(tmp_path):
    d = good()
    d["thresholds"] = {"angular_deg": 12.5, "translation": 1.15}
    spec = load_scene(write(tmp_path, d))
    assert (spec.thresholds.angular_deg, spec.thresholds.translation) == (12.5, 1.15)
    assert scene_to_dict(spec)["thresholds"] == {"angular_deg": 12.5, "translation": 1.15}
    assert parse_scene(tomllib.loads(dump_scene(spec))) == spec


@pytest.mark.parametrize("kind", ["U", "C"])
@pytest.mark.parametrize("seed", [0, 1, 7])
@pytest.mark.parametrize("preset", ["T1", "T3"])
def test_generated_scene_round_trips_and_is_a_valid_file(kind, seed, preset):
    spec = generate(kind, seed, moves=12, thresholds=PRESETS[preset])
    back = parse_scene(tomllib.loads(dump_scene(spec)), "generated.toml")
    assert back == spec


SCENES = sorted((REPO / "config" / "scenes").glob("*.toml"))


@pytest.mark.parametrize("path", SCENES, ids=[p.name for p in SCENES])
def test_shipped_scene_files_load_and_round_trip(path):
    spec = load_scene(path)
    assert parse_scene(tomllib.loads(dump_scene(spec))) == spec


# --- bad files: wrong or unknown keys ---------------------------------------------------------

def test_unknown_top_level_key(tmp_path):
    d = good()
    d["colour"] = "red"
    assert_refused(write(tmp_path, d), "colour", "unknown key")


def test_misspelled_key_is_unknown_and_the_real_one_missing(tmp_path):
    d = good()
    d["props"][1]["positon"] = d["props"][1].pop("position")
    path = write(tmp_path, d)
    assert_refused(path, "props[1].positon", "unknown key")
    assert_refused(path, "props[1].position", "missing")


def test_unknown_key_in_a_table(tmp_path):
    d = good()
    d["table"]["height"] = 0.75
    assert_refused(write(tmp_path, d), "table.height", "unknown key")


def test_unknown_threshold_preset(tmp_path):
    d = good()
    d["thresholds"]["preset"] = "T4"
    assert_refused(write(tmp_path, d), "thresholds.preset", "T1")


def test_wrong_type_of_value(tmp_path):
    d = good()
    d["objects"][0]["position"] = "near the king"
    assert_refused(write(tmp_path, d), "objects[0].position", "valid")


def test_three_coordinates_for_a_planar_position(tmp_path):
    d = good()
    d["props"][0]["position"] = [0.5, 0.5, 0.1]
    assert_refused(write(tmp_path, d), "props[0].position", "2 items")


def test_non_positive_sizes(tmp_path):
    d = good()
    d["props"][0]["size"] = 0.0
    d["table"]["size"] = [2.0, -1.0]
    path = write(tmp_path, d)
    assert_refused(path, "props[0].size", "greater than 0")
    assert_refused(path, "table.size[1]", "greater than 0")


@pytest.mark.parametrize("value", [[True, 0.5], ["0.5", 0.5]], ids=["bool", "string"])
def test_coordinate_of_the_wrong_toml_type(tmp_path, value):
    d = good()
    d["props"][0]["position"] = value
    assert_refused(write(tmp_path, d), "props[0].position[0]", "")


# --- missing fields ---------------------------------------------------------------------------

@pytest.mark.parametrize("where, key, field", [
    (None, "name", "name"),
    ("users", "users[0].reset_point", "reset_point"),
    ("props", "props[1].id", "id"),
    ("objects", "objects[2].position", "position"),
    ("script", "script[0].target", "target"),
])
def test_missing_field(tmp_path, where, key, field):
    d = good()
    if where is None:
        del d[field]
    else:
        index = int(key.split("[")[1].split("]")[0])
        del d[where][index][field]
    assert_refused(write(tmp_path, d), key, "missing")


@pytest.mark.parametrize("section", ["users", "props", "objects"])
def test_missing_section(tmp_path, section):
    d = good()
    del d[section]
    if section != "objects":  # the script and owners would also (rightly) complain otherwise
        d.pop("script")
        for o in d["objects"]:
            o.pop("owner", None)
    assert_refused(write(tmp_path, d), section, "missing")


def test_empty_section(tmp_path):
    d = good()
    d["props"] = []
    assert_refused(write(tmp_path, d), "props", "at least 1")


def test_thresholds_half_custom(tmp_path):
    d = good()
    d["thresholds"] = {"angular_deg": 10.0}
    assert_refused(write(tmp_path, d), "thresholds", "both angular_deg and translation")


# --- positions off the table ------------------------------------------------------------------

@pytest.mark.parametrize("where, index, field, value, problem", [
    ("props", 0, "position", [0.04, 1.0], "footprint"),  # centre on the table, footprint not
    ("props", 1, "position", [2.5, 1.0], "off the"),
    ("objects", 1, "position", [1.0, 2.01], "off the"),
    ("objects", 0, "position", [-0.01, 1.0], "off the"),
    ("users", 0, "reset_point", [2.1, 0.05], "off the"),
    ("users", 0, "rest_point", [1.0, -0.2], "off the"),
    ("users", 0, "hand", [3.0, 3.0], "off the"),
    ("script", 1, "target", [0.8, 2.2], "off the"),
])
def test_position_off_the_table(tmp_path, where, index, field, value, problem):
    d = good()
    d[where][index][field] = value
    msg = assert_refused(write(tmp_path, d), f"{where}[{index}].{field}", problem, "table")
    assert "2 × 2 m" in msg


def test_off_the_table_uses_the_table_size(tmp_path):
    d = good()
    d["table"]["size"] = [1.0, 0.5]
    d["users"] = [{"id": "u1", "reset_point": [0.95, 0.05]}]
    d["props"] = [{"id": "R1", "position": [0.8, 0.3]}, {"id": "R2", "position": [0.2, 0.47]}]
    d["objects"] = [{"id": "V1", "position": [0.5, 0.25]}]
    d["script"] = [{"user": "u1", "object": "V1", "target": [0.9, 0.4]}]
    path = write(tmp_path, d)
    msg = assert_refused(path, "props[1].position", "footprint", "1 × 0.5 m")
    assert "props[0]" not in msg
    d["props"][1]["position"] = [0.2, 0.3]
    assert load_scene(write(tmp_path, d, "fixed.toml")).table.size == (1.0, 0.5)


def test_prop_flush_with_the_edge_is_on_the_table(tmp_path):
    d = good()
    d["props"][1]["position"] = [1.95, 1.95]  # footprint 1.90..2.00: touches the edges only
    assert load_scene(write(tmp_path, d)).props[1].position == (1.95, 1.95)


# --- overlapping props ------------------------------------------------------------------------

def test_two_props_overlapping(tmp_path):
    d = good()
    d["props"][1]["position"] = [0.6, 0.58]  # R1 is 0.12 wide at (0.5, 0.5): reach 0.11
    msg = assert_refused(write(tmp_path, d), "props[1].position", "overlaps", "R1", "R2")
    assert "props[0]" in msg


def test_props_clearly_apart_do_not_overlap(tmp_path):
    d = good()
    d["props"][1]["position"] = [0.62, 0.5]  # 0.12 apart on x, reach 0.11
    assert load_scene(write(tmp_path, d)).props[1].position == (0.62, 0.5)


@pytest.mark.parametrize("a, b, size_a", [((0.5, 0.5), (0.6, 0.5), None), ((0.5, 0.5), (0.61, 0.5), 0.12)],
                         ids=["default_size", "own_size"])
def test_props_that_only_touch_do_not_overlap(tmp_path, a, b, size_a):
    d = good()
    d["props"][0] = {"id": "R1", "position": list(a)} | ({} if size_a is None else {"size": size_a})
    d["props"][1]["position"] = list(b)  # exactly (size_a + 0.10) / 2 apart on x: touching
    assert load_scene(write(tmp_path, d)).props[1].position == b


def test_overlap_uses_each_props_own_size(tmp_path):
    d = good()
    d["props"][0]["size"] = 0.4
    d["props"][0]["position"] = [1.0, 1.0]
    d["props"][1]["position"] = [1.24, 1.1]  # reach (0.4 + 0.1) / 2 = 0.25 on both axes
    assert_refused(write(tmp_path, d), "props[1].position", "overlaps")


def test_duplicate_ids(tmp_path):
    d = good()
    d["props"][1]["id"] = "R1"
    d["props"][1]["position"] = [1.5, 1.5]
    assert_refused(write(tmp_path, d), "props[1].id", "duplicate", "R1")


# --- unknown users and objects ----------------------------------------------------------------

def test_object_owned_by_an_unknown_user(tmp_path):
    d = good()
    d["objects"][2]["owner"] = "u9"
    assert_refused(write(tmp_path, d), "objects[2].owner", "unknown user", "u9")


def test_script_by_an_unknown_user(tmp_path):
    d = good()
    d["script"][1]["user"] = "u9"
    assert_refused(write(tmp_path, d), "script[1].user", "unknown user", "u9")


def test_script_moves_an_unknown_object(tmp_path):
    d = good()
    d["script"][0]["object"] = "V9"
    assert_refused(write(tmp_path, d), "script[0].object", "unknown object", "V9")


def test_script_captures_an_unknown_object(tmp_path):
    d = good()
    d["script"][1]["captures"] = "V9"
    assert_refused(write(tmp_path, d), "script[1].captures", "unknown object", "V9")


def test_script_moves_a_captured_object(tmp_path):
    d = good()
    d["script"].append({"user": "u1", "object": "V3", "target": [1.0, 1.6]})
    assert_refused(write(tmp_path, d), "script[2].object", "captured", "V3")


def test_script_moves_another_users_object(tmp_path):
    d = good()
    d["script"][0]["object"] = "V2"  # u2's
    assert_refused(write(tmp_path, d), "script[0].object", "belongs to", "u2", "u1")


def test_anyone_may_move_an_unowned_object(tmp_path):
    d = good()
    d["script"][0]["object"] = "V3"
    d["script"][1].pop("captures")
    spec = load_scene(write(tmp_path, d))
    assert spec.script[0].object == "V3"


def test_every_problem_is_reported(tmp_path):
    d = good()
    d["objects"][0]["owner"] = "u8"
    d["script"][1]["user"] = "u9"
    d["props"][0]["position"] = [5.0, 0.5]
    lines = refused(write(tmp_path, d))
    keys = {ln.split(": ")[1] for ln in lines}
    assert {"objects[0].owner", "script[1].user", "props[0].position"} <= keys


# --- non-finite numbers (TOML nan / inf) --------------------------------------------------------

@pytest.mark.parametrize("old, new, key", [
    ("position = [0.5, 0.5]", "position = [nan, 0.5]", "props[0].position[0]"),
    ("position = [1.3, 1.4]", "position = [1.3, -inf]", "objects[1].position[1]"),
    ("size = [2.0, 2.0]", "size = [inf, 2.0]", "table.size[0]"),
    ("size = 0.12", "size = nan", "props[0].size"),
    ("reset_point = [1.95, 0.05]", "reset_point = [+inf, 0.05]", "users[0].reset_point[0]"),
    ("target = [1.2, 0.8]", "target = [1.2, nan]", "script[0].target[1]"),
    ('preset = "T2"', "angular_deg = nan\ntranslation = 1.2", "thresholds.angular_deg"),
    ('preset = "T2"', "angular_deg = 15.0\ntranslation = inf", "thresholds.translation"),
])
def test_non_finite_number(tmp_path, old, new, key):
    assert GOOD.count(old) == 1
    path = write(tmp_path, GOOD.replace(old, new))
    assert_refused(path, key, "finite")


# --- thresholds given twice ---------------------------------------------------------------------

def test_thresholds_both_preset_and_custom(tmp_path):
    path = write(tmp_path, GOOD.replace('preset = "T2"', 'preset = "T2"\nangular_deg = 10.0'))
    assert_refused(path, "thresholds", "either preset", "not both")


# --- not a scene file at all ------------------------------------------------------------------

def test_not_toml(tmp_path):
    path = write(tmp_path, 'name = "tiny"\n[[users]\nid = = "u1"\n')
    lines = refused(path)
    assert "not valid TOML" in lines[0]


def test_not_toml_json(tmp_path):
    path = write(tmp_path, '{"name": "tiny", "users": []}')
    assert "not valid TOML" in refused(path)[0]


def test_binary_file_is_refused_not_a_traceback(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_bytes(b"\x89PNG\r\n\x1a\n\xff\xfe\x00\x01binary")
    refused(path)


def test_missing_file(tmp_path):
    path = tmp_path / "nowhere.toml"
    lines = refused(path)
    assert "cannot read" in lines[0]


def test_directory_instead_of_a_file(tmp_path):
    lines = refused(tmp_path)
    assert "cannot read" in lines[0]


def test_parse_scene_names_its_source():
    d = good()
    d["colour"] = "red"
    with pytest.raises(SceneFileError, match=r"^board\.toml: colour: unknown key$"):
        parse_scene(d, "board.toml")


def test_scene_file_error_is_a_value_error():
    assert issubclass(SceneFileError, ValueError)


# --- the CLI ----------------------------------------------------------------------------------

def simulate(path: Path, *extra: str) -> int:
    return main(["simulate", "--scene", str(path), "--seeds", "1", "--moves", "2", "--methods", "cc1",
                 "--workers", "1", "--no-progress", *extra])


BAD_FILES = {
    "unknown_key": (lambda d: d.update(colour="red"), "colour", "unknown key"),
    "missing_field": (lambda d: d["users"][0].pop("reset_point"), "users[0].reset_point", "missing"),
    "off_table": (lambda d: d["props"][0].update(position=[2.5, 0.5]), "props[0].position", "off the"),
    "overlap": (lambda d: d["props"][1].update(position=[0.55, 0.55]), "props[1].position", "overlaps"),
    "unknown_owner": (lambda d: d["objects"][0].update(owner="u9"), "objects[0].owner", "unknown user"),
    "unknown_object": (lambda d: d["script"][0].update(object="V9"), "script[0].object", "unknown object"),
    "other_users_object": (lambda d: d["script"][0].update(object="V2"), "script[0].object", "belongs to"),
    "both_thresholds": (lambda d: d["thresholds"].update(translation=1.3), "thresholds", "not both"),
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_cli_refuses_bad_scene_with_exit_code_2(tmp_path, capsys, case):
    edit, key, problem = BAD_FILES[case]
    d = good()
    edit(d)
    path = write(tmp_path, d)
    assert simulate(path) == 2
    cap = capsys.readouterr()
    assert f"{path}: {key}: " in cap.err
    assert problem in cap.err
    assert "Traceback" not in cap.err
    assert cap.out == ""


@pytest.mark.parametrize("text, problem", [
    ("position = [nan, 0.5]", "finite"),
    ("[[users]\n", "not valid TOML"),
], ids=["nan", "not_toml"])
def test_cli_refuses_non_finite_and_non_toml(tmp_path, capsys, text, problem):
    path = write(tmp_path, GOOD.replace("position = [0.5, 0.5]", text))
    assert simulate(path) == 2
    cap = capsys.readouterr()
    assert str(path) in cap.err and problem in cap.err
    assert "Traceback" not in cap.err


def test_cli_refuses_missing_file(tmp_path, capsys):
    path = tmp_path / "missing.toml"
    assert simulate(path) == 2
    cap = capsys.readouterr()
    assert f"{path}: cannot read" in cap.err
    assert "Traceback" not in cap.err


def test_cli_runs_a_good_scene(tmp_path, capsys):
    assert simulate(write(tmp_path, GOOD)) == 0
    cap = capsys.readouterr()
    assert "scene tiny" in cap.out and "cc1" in cap.out
    assert cap.err == ""


def test_cli_refuses_binary_file(tmp_path, capsys):
    path = tmp_path / "scene.toml"
    path.write_bytes(b"\xff\xfe\x00\x01binary")
    assert simulate(path) == 2
    cap = capsys.readouterr()
    assert str(path) in cap.err and "Traceback" not in cap.err


def test_cli_refuses_scene_whose_user_owns_nothing_to_move(tmp_path, capsys):
    d = good()
    del d["script"]
    for o in d["objects"]:
        o["owner"] = "u2"  # u1 owns nothing, and no script says what u1 should do
    path = write(tmp_path, d)
    try:
        rc = simulate(path)
    except Exception as e:  # noqa: BLE001 - the bug: an exception escapes main
        pytest.fail(f"main raised {type(e).__name__}: {e}")
    assert rc == 2
    cap = capsys.readouterr()
    assert str(path) in cap.err and "u1" in cap.err
    assert "Traceback" not in cap.err
