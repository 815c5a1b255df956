"""clients.calibration and fit_rigid: the tracking → table transform, the roles file, `pihr calibrate`
(clients/cli/calibrate.py). Writing roles files in detail: test_calibration_writer.py."""

from __future__ import annotations

import math
import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from pihr.clients.calibration.checks import CalibrationError
from pihr.clients.calibration.fit import calibrate
from pihr.clients.calibration.roles import Device, Roles, load_roles, parse_roles
from pihr.clients.calibration.writer import update_transform, write_roles
from pihr.clients.cli.calibrate import main
from pihr.clients.trackers.transform import Rigid, fit_rigid
from tests.support import REPO

ROOT = REPO
EXAMPLE = ROOT / "config" / "trackers" / "example-roles.toml"
Y_UP_TO_Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def random_transform(rng) -> Rigid:
    return Rigid(Rotation.random(random_state=rng.integers(1 << 30)).as_matrix(), rng.uniform(-2, 2, 3))


def rotation_error_deg(a, b) -> float:
    return math.degrees(Rotation.from_matrix(a @ b.T).magnitude())


# ---------------------------------------------------------------------------------------------- fit_rigid


@pytest.mark.parametrize("seed", range(20))
def test_fit_recovers_a_known_transform_from_noisy_points(seed):
    rng = np.random.default_rng(seed)
    true = random_transform(rng)
    sigma = 1e-3
    src = rng.uniform(-1, 1, (8, 3))
    dst = true.apply(src) + rng.normal(scale=sigma, size=(8, 3))
    fit, rms = fit_rigid(src, dst)
    assert fit.scale == 1.0
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0, abs=1e-12)
    assert rotation_error_deg(fit.rotation, true.rotation) < 0.5
    assert np.linalg.norm(fit.translation - true.translation) < 3e-3
    # 3N residual components, 6 fitted: E[rms²] = σ²(3N − 6)/N
    expected = sigma * math.sqrt((3 * 8 - 6) / 8)
    assert 0.3 * expected < rms < 2.0 * expected
    assert rms == pytest.approx(np.sqrt(np.mean(np.sum((dst - fit.apply(src)) ** 2, axis=1))), rel=1e-12)


def test_fit_residual_is_sigma_on_average():
    rng = np.random.default_rng(100)
    sigma, n = 1e-3, 8
    ms = []
    for _ in range(300):
        true = random_transform(rng)
        src = rng.uniform(-1, 1, (n, 3))
        _, rms = fit_rigid(src, true.apply(src) + rng.normal(scale=sigma, size=(n, 3)))
        ms.append(rms ** 2)
    assert np.mean(ms) == pytest.approx(sigma ** 2 * (3 * n - 6) / n, rel=0.1)


def test_fit_exact_points():
    rng = np.random.default_rng(11)
    for _ in range(50):
        true = random_transform(rng)
        src = rng.uniform(-1, 1, (rng.integers(3, 12), 3))
        fit, rms = fit_rigid(src, true.apply(src))
        assert rms < 1e-9
        assert fit.allclose(true, atol=1e-9)


def test_fit_three_coplanar_points_picks_the_rotation_not_its_mirror():
    # three points span a plane: the cross-covariance has rank 2 and only the det fix tells the
    # rotation from the reflection through that plane
    rng = np.random.default_rng(12)
    for _ in range(200):
        true = random_transform(rng)
        src = rng.uniform(-1, 1, (3, 3))
        fit, rms = fit_rigid(src, true.apply(src))
        assert np.linalg.det(fit.rotation) > 0
        assert rms < 1e-9 and fit.allclose(true, atol=1e-8)


def test_fit_with_scale():
    rng = np.random.default_rng(13)
    true = Rigid(random_transform(rng).rotation, [0.1, 0.2, 0.3], 1.05)
    src = rng.uniform(-1, 1, (10, 3))
    fit, rms = fit_rigid(src, true.apply(src), scale=True)
    assert fit.scale == pytest.approx(1.05, abs=1e-12) and rms < 1e-9
    rigid, rms_rigid = fit_rigid(src, true.apply(src))
    assert rigid.scale == 1.0 and rms_rigid > 1e-3


def test_reflection_still_gives_a_proper_rotation():
    rng = np.random.default_rng(14)
    src = rng.uniform(-1, 1, (8, 3))
    dst = src * np.array([-1.0, 1.0, 1.0])  # a mirror: the best orthogonal fit has det −1
    u, _, vt = np.linalg.svd((dst - dst.mean(0)).T @ (src - src.mean(0)))
    assert np.linalg.det(u @ vt) < 0  # so the fix is really exercised
    fit, rms = fit_rigid(src, dst)
    assert np.linalg.det(fit.rotation) == pytest.approx(1.0, abs=1e-12)
    assert np.allclose(fit.rotation @ fit.rotation.T, np.eye(3), atol=1e-12)
    assert rms > 0.1  # a mirror cannot be fitted


@pytest.mark.parametrize("src, match", [
    (np.array([[0, 0, 0], [1, 1, 1], [2, 2, 2], [-3, -3, -3.0]]), "collinear"),
    (np.array([[0, 0, 0], [1, 0, 0], [2, 1e-9, 0]]), "collinear"),
    (np.ones((4, 3)), "coincident"),
    (np.array([[0, 0, 0], [1, 0, 0.0]]), "too few"),
    (np.zeros((0, 3)), "too few"),
])
def test_degenerate_points_refused(src, match):
    with pytest.raises(ValueError, match=match):
        fit_rigid(src, src)
    with pytest.raises(ValueError, match=match):
        calibrate(list(zip(src, src)))


def test_calibrate_per_point_residuals():
    rng = np.random.default_rng(15)
    true = random_transform(rng)
    src = rng.uniform(-1, 1, (6, 3))
    dst = true.apply(src)
    dst[2] += [0.0, 0.0, 0.02]
    fit, rms, per_point = calibrate(list(zip(src.tolist(), dst.tolist())))
    assert per_point.shape == (6,)
    assert int(np.argmax(per_point)) == 2
    assert rms == pytest.approx(math.sqrt(np.mean(per_point ** 2)), rel=1e-12)
    assert np.allclose(per_point, np.linalg.norm(dst - fit.apply(src), axis=1))


# ---------------------------------------------------------------------------------------------- roles file


def test_example_roles_file():
    roles = load_roles(EXAMPLE)
    assert roles.hand_serials() == {"u1": "LHR-0000A001", "u2": "LHR-0000A002"}
    assert sorted(roles.prop_serials().values()) == ["R1", "R2", "R3", "R4"]
    assert np.array_equal(roles.transform.rotation, Y_UP_TO_Z_UP)
    # OpenVR: x right, y up, −z forward → table: x right, y forward, z up
    o = np.array(roles.to_table("LHR-0000A001", [0.0, 0.0, 0.0]))
    assert np.allclose(np.array(roles.to_table("LHR-0000A001", [1.0, 0.0, 0.0])) - o, [1, 0, 0])
    assert np.allclose(np.array(roles.to_table("LHR-0000A001", [0.0, 1.0, 0.0])) - o, [0, 0, 1])
    assert np.allclose(np.array(roles.to_table("LHR-0000A001", [0.0, 0.0, -1.0])) - o, [0, 1, 0])


def sample_roles() -> Roles:
    devices = [Device("LHR-1234ABCD", "hand", user="u1"), Device("LHR-00000002", "hand", user="u 2\"\\é"),
               Device("LHR-AAAA0001", "prop", prop="R1"), Device("LHR-AAAA0002", "prop", prop="R2")]
    t = Rigid(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix() @ Y_UP_TO_Z_UP, [1.0 / 3, -0.3, 1e-17], 0.999)
    return Roles({d.serial: d for d in devices}, t)


def test_roles_round_trip(tmp_path):
    roles = sample_roles()
    path = tmp_path / "roles.toml"
    write_roles(path, roles)
    back = load_roles(path)
    assert back == roles
    assert list(back.devices) == list(roles.devices)
    assert back.hand_serial("u1") == "LHR-1234ABCD"
    assert back.hand_serial("u 2\"\\é") == "LHR-00000002"
    assert back.prop_serials() == {"LHR-AAAA0001": "R1", "LHR-AAAA0002": "R2"}
    with pytest.raises(KeyError, match="u9"):
        back.hand_serial("u9")
    with pytest.raises(KeyError, match="LHR-NOPE"):
        back.to_table("LHR-NOPE", [0, 0, 0])
    p = [0.5, 1.2, -0.4]
    assert np.allclose(back.to_table("LHR-AAAA0001", p), roles.transform.apply(p), atol=1e-15)


def test_update_transform_keeps_the_rest_of_the_file(tmp_path):
    path = tmp_path / "roles.toml"
    shutil.copy(EXAMPLE, path)
    before = load_roles(path)
    new = Rigid(Rotation.from_rotvec([0, 0, 0.05]).as_matrix() @ Y_UP_TO_Z_UP, [1.1, -0.25, -0.74])
    update_transform(path, new, ["a test"])
    text = path.read_text(encoding="utf-8")
    after = load_roles(path)
    assert after.devices == before.devices and after.transform == new
    assert "# user u1: right hand" in text and "# a test" in text
    assert "uncalibrated starting point" in EXAMPLE.read_text(encoding="utf-8")
    assert "uncalibrated starting point" not in text  # the old section's comments went with it
    assert text.splitlines().count("[table_from_tracking]") == 1
    # a file whose table is not the last one (rewritten whole), and one without a table at all
    other = tmp_path / "b.toml"
    other.write_text('[table_from_tracking]\nrotation = [[1,0,0],[0,1,0],[0,0,1]]\ntranslation = [0,0,0]\n\n'
                     '# the hand\n[[devices]]\nserial = "S1"\nrole = "hand"\nuser = "u1"\n', encoding="utf-8")
    update_transform(other, new)
    assert load_roles(other).transform == new and load_roles(other).hand_serial("u1") == "S1"
    bare = tmp_path / "c.toml"
    bare.write_text('devices = []\n', encoding="utf-8")
    update_transform(bare, new)
    assert load_roles(bare).transform == new
    inline = tmp_path / "d.toml"  # a layout the text edit cannot handle: rewritten whole
    inline.write_text('devices = []\ntable_from_tracking = { rotation = [[1,0,0],[0,1,0],[0,0,1]], '
                      'translation = [0,0,0] }\n', encoding="utf-8")
    update_transform(inline, new)
    assert load_roles(inline).transform == new


GOOD_TRANSFORM = "[table_from_tracking]\nrotation = [[1,0,0],[0,0,-1],[0,1,0]]\ntranslation = [0,0,0]\n"


def dev(serial, role, **kw):
    extra = "".join(f'{k} = "{v}"\n' for k, v in kw.items())
    return f'[[devices]]\nserial = "{serial}"\nrole = "{role}"\n{extra}\n'


@pytest.mark.parametrize("body, key, problem", [
    (dev("A", "foot", user="u1") + GOOD_TRANSFORM, "devices[0].role", "unknown role 'foot'"),
    (dev("A", "hand", user="u1") + dev("A", "prop", prop="R1") + GOOD_TRANSFORM,
     "devices[1].serial", "serial 'A' is listed twice (also devices[0])"),
    (dev("A", "prop", prop="R1") + dev("B", "prop", prop="R1") + GOOD_TRANSFORM,
     "devices[1].prop", "prop 'R1' has a tracker already (devices[0])"),
    (dev("A", "hand", user="u1") + dev("B", "hand", user="u1") + GOOD_TRANSFORM,
     "devices[1].user", "user 'u1' has a hand tracker already (devices[0])"),
    (dev("A", "hand") + GOOD_TRANSFORM, "devices[0].user", "missing"),
    (dev("A", "prop", prop="R1", user="u1") + GOOD_TRANSFORM, "devices[0].user", "not a key of a prop device"),
    ('[[devices]]\nrole = "hand"\nuser = "u1"\n' + GOOD_TRANSFORM, "devices[0].serial", "missing"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM.replace("[0,1,0]]", "[0,1.001,0]]"),
     "table_from_tracking.rotation", "not orthonormal"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM.replace("[0,0,-1]", "[0,0,1]"),
     "table_from_tracking.rotation", "a reflection (determinant −1)"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM.replace("translation = [0,0,0]", "translation = [0,nan,0]"),
     "table_from_tracking.translation[1]", "non-finite number nan"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM.replace("[1,0,0]", "[inf,0,0]"),
     "table_from_tracking.rotation[0][0]", "non-finite number inf"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM + "scale = -inf\n", "table_from_tracking.scale", "non-finite"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM + "scale = 0\n", "table_from_tracking.scale", "must be positive"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM.replace("translation = [0,0,0]", "translation = [0,0]"),
     "table_from_tracking.translation", "expected 3 numbers, got a list of 2"),
    (dev("A", "hand", user="u1") + GOOD_TRANSFORM.replace("[0,1,0]]", '[0,1,"0"]]'),
     "table_from_tracking.rotation[2][2]", "expected a number"),
    (dev("A", "hand", user="u1"), "table_from_tracking", "missing"),
    ("devises = []\n" + GOOD_TRANSFORM, "devises", "unknown key"),
])
def test_validation_errors(tmp_path, body, key, problem):
    path = tmp_path / "roles.toml"
    path.write_text(body, encoding="utf-8")
    with pytest.raises(CalibrationError) as e:
        load_roles(path)
    assert isinstance(e.value, ValueError)
    lines = str(e.value).splitlines()
    assert any(ln.startswith(f"{path}: {key}: ") and problem in ln for ln in lines), lines


def test_every_problem_is_reported_and_good_files_pass(tmp_path):
    body = dev("A", "foot") + dev("A", "hand", user="u1") + GOOD_TRANSFORM.replace("[1,0,0]", "[2,0,0]")
    with pytest.raises(CalibrationError) as e:
        parse_roles(tomllib.loads(body), "f.toml")
    assert len(str(e.value).splitlines()) == 3
    assert parse_roles(tomllib.loads(dev("A", "hand", user="u1") + GOOD_TRANSFORM), "f.toml").hand_serial("u1") == "A"
    # a near-orthonormal rotation within 1e-6 passes
    near = GOOD_TRANSFORM.replace("[1,0,0]", "[1.0000001,0,0]")
    assert parse_roles(tomllib.loads(dev("A", "hand", user="u1") + near), "f.toml").transform is not None
    # without a transform, only when asked for
    r = parse_roles(tomllib.loads(dev("A", "hand", user="u1")), "f.toml", require_transform=False)
    assert r.transform is None
    with pytest.raises(CalibrationError, match="table_from_tracking: missing"):
        r.to_table("A", [0, 0, 0])


def test_bad_toml_and_missing_file(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[[devices]\n", encoding="utf-8")
    with pytest.raises(CalibrationError, match=rf"^{bad}: not valid TOML"):
        load_roles(bad)
    with pytest.raises(CalibrationError, match="cannot read"):
        load_roles(tmp_path / "nope.toml")


# ---------------------------------------------------------------------------------------------- pihr calibrate


def recorded_points(true: Rigid, n=6, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    table = np.column_stack([rng.uniform(0, 2, n), rng.uniform(0, 2, n), rng.uniform(0, 0.3, n)])
    tracking = true.inverse().apply(table) + rng.normal(scale=noise, size=(n, 3))
    return tracking, table


def write_csv(path, tracking, table, header=True):
    rows = ["tx,ty,tz,x,y,z"] if header else []
    rows += [",".join(repr(float(v)) for v in (*a, *b)) for a, b in zip(tracking, table)]
    path.write_text("# recorded by hand\n" + "\n".join(rows) + "\n", encoding="utf-8")


TRUE = Rigid(Rotation.from_rotvec([0.01, -0.02, 0.3]).as_matrix() @ Y_UP_TO_Z_UP, [1.02, -0.28, -0.76])


def test_main_end_to_end(tmp_path, capsys):
    roles = tmp_path / "roles.toml"
    shutil.copy(EXAMPLE, roles)
    pts = tmp_path / "points.csv"
    write_csv(pts, *recorded_points(TRUE, noise=0.5e-3))
    assert main(["--roles", str(roles), "--points", str(pts)]) == 0
    out = capsys.readouterr().out
    assert "RMS residual" in out and f"wrote {roles}" in out
    assert sum(ln.strip().startswith(f"{i}:") for i in range(1, 7) for ln in out.splitlines()) == 6
    after = load_roles(roles)
    assert after.devices == load_roles(EXAMPLE).devices
    assert rotation_error_deg(after.transform.rotation, TRUE.rotation) < 0.1
    assert np.linalg.norm(after.transform.translation - TRUE.translation) < 2e-3
    assert "# user u1: right hand" in roles.read_text(encoding="utf-8")


def test_main_toml_points_and_scale(tmp_path, capsys):
    roles = tmp_path / "roles.toml"
    shutil.copy(EXAMPLE, roles)
    tracking, table = recorded_points(Rigid(TRUE.rotation, TRUE.translation, 1.02))
    pts = tmp_path / "points.toml"
    pts.write_text("".join(f"[[points]]\nname = \"p{i}\"\ntracking = {list(map(float, a))}\ntable = {list(map(float, b))}\n"
                           for i, (a, b) in enumerate(zip(tracking, table))), encoding="utf-8")
    assert main(["--roles", str(roles), "--points", str(pts), "--scale"]) == 0
    assert load_roles(roles).transform.scale == pytest.approx(1.02, abs=1e-9)


def test_main_residual_too_large(tmp_path, capsys):
    roles = tmp_path / "roles.toml"
    shutil.copy(EXAMPLE, roles)
    before = roles.read_bytes()
    tracking, table = recorded_points(TRUE)
    table[3] += [0.0, 0.03, 0.0]  # one point recorded 3 cm off
    pts = tmp_path / "points.csv"
    write_csv(pts, tracking, table, header=False)
    assert main(["--roles", str(roles), "--points", str(pts)]) == 1
    cap = capsys.readouterr()
    assert "exceeds --max-residual 5 mm" in cap.err and "point 4" in cap.err
    assert "<- largest" in next(ln for ln in cap.out.splitlines() if ln.strip().startswith("4:"))
    assert roles.read_bytes() == before  # not written
    assert main(["--roles", str(roles), "--points", str(pts), "--max-residual", "50"]) == 0
    assert roles.read_bytes() != before
    shutil.copy(EXAMPLE, roles)
    assert main(["--roles", str(roles), "--points", str(pts), "--force"]) == 1
    assert roles.read_bytes() != before


@pytest.mark.parametrize("content, problem", [
    ("1,2,3,4,5\n0,0,0,0,0,0\n1,0,0,1,0,0\n", "line 1: expected 6 numbers"),
    ("tx,ty,tz,x,y,z\n0,0,0,0,0,0\n1,0,0,1,0,zero\n0,1,0,0,1,0\n", "line 3: 'zero' is not a number"),
    ("0,0,0,0,0,0\n1,0,0,1,0,nan\n0,1,0,0,1,0\n", "line 2: non-finite number 'nan'"),
    ("0,0,0,0,0,0\n1,0,0,1,0,0\n", "2 points, need at least 3"),
    ("0,0,0,0,0,0\n1,1,1,1,1,1\n2,2,2,2,2,2\n", "collinear"),
    (b"\xff\xfe\n", "not a UTF-8 text file"),
])
def test_main_bad_points_file(tmp_path, capsys, content, problem):
    roles = tmp_path / "roles.toml"
    shutil.copy(EXAMPLE, roles)
    before = roles.read_bytes()
    pts = tmp_path / "points.csv"
    if isinstance(content, bytes):
        pts.write_bytes(content)
    else:
        pts.write_text(content, encoding="utf-8")
    assert main(["--roles", str(roles), "--points", str(pts)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"pihr calibrate: {pts}: ") and problem in err[0], err
    assert roles.read_bytes() == before


def test_main_bad_roles_file_and_arguments(tmp_path, capsys):
    roles = tmp_path / "roles.toml"
    roles.write_text(dev("A", "foot", user="u1"), encoding="utf-8")
    pts = tmp_path / "points.csv"
    write_csv(pts, *recorded_points(TRUE))
    assert main(["--roles", str(roles), "--points", str(pts)]) == 2
    assert "devices[0].role: unknown role 'foot'" in capsys.readouterr().err
    assert main(["--roles", str(tmp_path / "nope.toml"), "--points", str(pts)]) == 2
    assert "cannot read" in capsys.readouterr().err
    assert main(["--points", str(pts)]) == 2  # argparse: --roles is required
    shutil.copy(EXAMPLE, roles)
    assert main(["--roles", str(roles), "--points", str(pts), "--max-residual", "-1"]) == 2
    assert main(["--roles", str(roles), "--points", str(pts), "--dry-run"]) == 0
    assert roles.read_bytes() == EXAMPLE.read_bytes()


def test_mounts_as_a_subcommand():
    import argparse

    from pihr.clients.cli import calibrate as command

    parser = argparse.ArgumentParser(prog="pihr")
    command.add(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["calibrate", "--roles", "r.toml", "--points", "p.csv"])
    assert args.func is command.run and args.roles == Path("r.toml") and args.max_residual == 5.0
