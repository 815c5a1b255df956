"""clients.calibration.writer (tomli-w) and the roles file's errors: what a roles file holds survives
write → load, `pihr calibrate` changes only [table_from_tracking], and a bad file is one clear line."""

from __future__ import annotations

import shutil
import tomllib

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pihr.clients.calibration.checks import CalibrationError
from pihr.clients.calibration.points import load_table_points
from pihr.clients.calibration.roles import Device, Roles, load_roles
from pihr.clients.calibration.writer import roles_to_toml, update_transform, write_roles
from pihr.clients.cli.calibrate import main
from pihr.clients.trackers.transform import Rigid
from tests.support import REPO

EXAMPLE = REPO / "config" / "trackers" / "example-roles.toml"
HEADER = "[table_from_tracking]"
NEW = Rigid(Rotation.from_rotvec([0.02, -0.01, 0.4]).as_matrix() @ [[1.0, 0, 0], [0, 0, -1], [0, 1, 0]],
            [1.0 / 3, -0.25, -0.74], 1.0)

# what the hand-written writer before tomli-w wrote (clients/calibration.py, roles_to_toml)
OLD_WRITER_FILE = """\
# pihr tracker roles: which tracker is whose hand or which prop, and the transform
# from tracking space to the table frame (see clients/calibration.py).

[[devices]]
serial = "LHR-1"
role = "hand"
user = "u1"

[[devices]]
serial = "LHR-2"
role = "prop"
prop = "R1"

[table_from_tracking]
# fitted by hand
# table = scale · rotation @ tracking + translation (metres; rotation rows)
rotation = [
    [1.0, 0.0, 0.0],
    [0.0, 0.0, -1.0],
    [0.0, 1.0, 0.0],
]
translation = [0.3333333333333333, -0.3, -0.75]
scale = 1.0
"""


def roles(transform: Rigid | None = NEW) -> Roles:
    devices = [Device("LHR-1234ABCD", "hand", user="u1"), Device("LHR-2", "hand", user='quote " back \\ é\tx'),
               Device("LHR-AAAA0001", "prop", prop="R1"), Device("LHR-AAAA0002", "prop", prop="R 2")]
    return Roles({d.serial: d for d in devices}, transform)


def head(text: str) -> str:
    return text[:text.index(HEADER)]


@pytest.mark.parametrize("transform", [NEW, Rigid(np.eye(3), [-0.0, 1e-17, 123456.789], 0.999), None])
def test_write_then_load_gives_the_same_roles_and_writing_again_the_same_text(tmp_path, transform):
    path = tmp_path / "roles.toml"
    write_roles(path, roles(transform), ["a comment", "two\nlines"])
    back = load_roles(path, require_transform=False)
    assert back == roles(transform) and list(back.devices) == list(roles().devices)
    if transform is not None:  # every float exactly, not to a tolerance
        assert np.array_equal(back.transform.rotation, transform.rotation)
        assert np.array_equal(back.transform.translation, transform.translation)
    text = path.read_text(encoding="utf-8")
    assert text.count("[[devices]]") == 4  # tables, as people write them, not an inline array
    assert ("# a comment\n# two\n# lines\n" in text) == (transform is not None)
    write_roles(tmp_path / "again.toml", back, ["a comment", "two\nlines"])
    assert (tmp_path / "again.toml").read_text(encoding="utf-8") == text


def test_written_file_has_the_documented_layout(tmp_path):
    """The same TOML data the hand-written writer produced: a file written today loads with an older pihr."""
    data = tomllib.loads(roles_to_toml(roles()))
    assert set(data) == {"devices", "table_from_tracking"}
    assert data["devices"][0] == {"serial": "LHR-1234ABCD", "role": "hand", "user": "u1"}
    assert data["devices"][2] == {"serial": "LHR-AAAA0001", "role": "prop", "prop": "R1"}
    assert data["table_from_tracking"] == NEW.to_dict()
    assert tomllib.loads(roles_to_toml(Roles({}, None))) == {"devices": []}


def test_a_file_of_the_old_writer_loads_and_is_recalibrated_in_place(tmp_path):
    path = tmp_path / "roles.toml"
    path.write_text(OLD_WRITER_FILE, encoding="utf-8")
    before = load_roles(path)
    assert before.hand_serial("u1") == "LHR-1" and before.transform.translation[0] == 1.0 / 3
    update_transform(path, NEW, ["refitted"])
    text = path.read_text(encoding="utf-8")
    assert head(text) == head(OLD_WRITER_FILE)
    assert "# refitted" in text and "# fitted by hand" not in text
    assert load_roles(path) == Roles(before.devices, NEW)


def test_update_keeps_everything_before_the_table_and_replaces_only_the_table(tmp_path):
    path = tmp_path / "roles.toml"
    shutil.copy(EXAMPLE, path)
    original = EXAMPLE.read_text(encoding="utf-8")
    returned = update_transform(path, NEW, ["first fit"])
    update_transform(path, NEW, ["second fit"])
    text = path.read_text(encoding="utf-8")
    assert head(text) == head(original)  # devices, their comments and blank lines, byte for byte
    assert text.splitlines().count(HEADER) == 1
    assert "# second fit" in text and "first fit" not in text  # the table's own comments are replaced
    after = load_roles(path)
    assert after == returned == Roles(load_roles(EXAMPLE).devices, NEW)
    assert after.transform == NEW and after.transform != load_roles(EXAMPLE).transform


def test_update_adds_a_missing_table_after_the_text(tmp_path):
    path = tmp_path / "roles.toml"
    text = '# my trackers\n[[devices]]\nserial = "S1"  # on the wrist\nrole = "hand"\nuser = "u1"\n'
    path.write_text(text, encoding="utf-8")
    update_transform(path, NEW)
    new = path.read_text(encoding="utf-8")
    assert new.startswith(text) and new.splitlines().count(HEADER) == 1
    assert load_roles(path) == Roles({"S1": Device("S1", "hand", user="u1")}, NEW)


@pytest.mark.parametrize("text", [
    # the table first: the devices after it must not be cut off
    '[table_from_tracking]\nrotation = [[1,0,0],[0,1,0],[0,0,1]]\ntranslation = [0,0,0]\n\n'
    '[[devices]]\nserial = "S1"\nrole = "hand"\nuser = "u1"\n\n'
    '[[devices]]\nserial = "S2"\nrole = "prop"\nprop = "R1"\n',
    # between the devices
    '[[devices]]\nserial = "S1"\nrole = "hand"\nuser = "u1"\n\n'
    '[table_from_tracking]\nrotation = [[1,0,0],[0,1,0],[0,0,1]]\ntranslation = [0,0,0]\n\n'
    '[[devices]]\nserial = "S2"\nrole = "prop"\nprop = "R1"\n',
    # inline, and as dotted keys
    'devices = [{serial = "S1", role = "hand", user = "u1"}, {serial = "S2", role = "prop", prop = "R1"}]\n'
    'table_from_tracking = { rotation = [[1,0,0],[0,1,0],[0,0,1]], translation = [0,0,0] }\n',
    'table_from_tracking.rotation = [[1,0,0],[0,1,0],[0,0,1]]\ntable_from_tracking.translation = [0,0,0]\n'
    'devices = [{serial = "S1", role = "hand", user = "u1"}, {serial = "S2", role = "prop", prop = "R1"}]\n',
], ids=["table-first", "table-between", "inline", "dotted"])
def test_update_of_another_layout_keeps_the_roles(tmp_path, text):
    path = tmp_path / "roles.toml"
    path.write_text(text, encoding="utf-8")
    update_transform(path, NEW)
    after = load_roles(path)
    assert list(after.devices) == ["S1", "S2"] and after.prop_of("S2") == "R1" and after.hand_serial("u1") == "S1"
    assert after.transform == NEW


@pytest.mark.parametrize("text, line", [
    ("[[devices]\n", "not valid TOML"),
    ('[[devices]]\nserial = "S1"\nrole = "foot"\n', "devices[0].role: unknown role 'foot'"),
    ('[[devices]]\nserial = "S1"\nrole = "hand"\nuser = "u1"\n[table_from_tracking]\nrotation = 1\n',
     "table_from_tracking.rotation: expected 3 rows of 3 numbers, got a list"),
])
def test_a_bad_roles_file_is_one_clear_line_and_stays_as_it_was(tmp_path, capsys, text, line):
    path = tmp_path / "roles.toml"
    path.write_text(text, encoding="utf-8")
    with pytest.raises(CalibrationError) as e:
        update_transform(path, NEW)
    assert str(e.value).splitlines()[0].startswith(f"{path}: ") and line in str(e.value)
    points = tmp_path / "points.csv"
    points.write_text("0,0,0,0,0,0\n1,0,0,1,0,0\n0,1,0,0,1,0\n0,0,1,0,0,1\n", encoding="utf-8")
    assert main(["--roles", str(path), "--points", str(points)]) == 2
    cap = capsys.readouterr()
    err = [ln for ln in cap.err.splitlines() if ln.strip()]
    assert err[0].startswith(f"pihr calibrate: {path}: ") and line in err[0], err
    assert "Traceback" not in cap.err and len(err) == len(str(e.value).splitlines())
    assert path.read_text(encoding="utf-8") == text


def test_table_points_that_cannot_be_read_are_a_clear_error(tmp_path, capsys):
    with pytest.raises(CalibrationError, match=r"nope\.csv: cannot read"):
        load_table_points(tmp_path / "nope.csv")
    bad = tmp_path / "t.csv"
    bad.write_text("x,y,z\n0,0,0\n1,0\n", encoding="utf-8")
    with pytest.raises(CalibrationError, match=rf"^{bad}: line 3: want x, y, z"):
        load_table_points(bad)
    bad.write_text("x,y,z\n0,0,0\n1,0,0\n0,1,0\n", encoding="utf-8")
    assert load_table_points(bad) == [(0.0, 0.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0)]
    # pihr calibrate --record reads them before it looks for OpenVR
    roles = tmp_path / "roles.toml"
    shutil.copy(EXAMPLE, roles)
    code = main(["--roles", str(roles), "--points", str(tmp_path / "p.csv"), "--record", "LHR-1",
                 "--table-points", str(tmp_path / "nope.csv")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "nope.csv: cannot read" in err[0], err
