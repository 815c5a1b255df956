"""Chess scenes: a scene file's ``[game]`` (docs/design.md §10) is read, defaulted, written back and every bad
one refused as ``FILE: game.KEY: PROBLEM``; the generator (``python -m pihr.server.scenes.chess``) writes the
shipped files, and at any square size and placement a valid scene with each piece on its square's centre and
the props on the table beside the board; ``pihr serve`` refuses a game scene in script mode."""

from __future__ import annotations

import tomllib
from pathlib import Path

import chess
import pytest
import tomli_w

from pihr.server.cli import main as pihr
from pihr.server.scenes.chess import chess_free_scene
from pihr.server.scenes.chess import main as generate
from pihr.server.scenes.scenario import CHESS_START
from pihr.server.scenes.scene_file import DEFAULT_SQUARE, SceneFileError, dump_scene, load_scene, parse_scene
from pihr.server.scenes.shipped import shipped_scenes
from tests.support import REPO

SCENES = REPO / "config" / "scenes"


def free() -> dict:
    """The shipped free chess scene as TOML data."""
    return tomllib.loads((SCENES / "chess-free.toml").read_text(encoding="utf-8"))


def write(tmp_path: Path, data: dict) -> Path:
    path = tmp_path / "game.toml"
    path.write_text(tomli_w.dumps(data), encoding="utf-8")
    return path


def refused(path: Path, key: str, *fragments: str) -> None:
    """Loading ``path`` fails with a line ``PATH: KEY: …`` holding every fragment; every line names the file."""
    with pytest.raises(SceneFileError) as info:
        load_scene(path)
    lines = str(info.value).splitlines()
    assert lines and all(ln.startswith(f"{path}: ") for ln in lines), lines
    hits = [ln for ln in lines if ln.startswith(f"{path}: {key}: ")]
    assert any(all(f.lower() in ln.lower() for f in fragments) for ln in hits), (key, fragments, lines)


# --- the [game] table --------------------------------------------------------------------------------

def test_the_shipped_free_scene_has_its_game():
    spec = load_scene(shipped_scenes()["chess-free"])
    g = spec.game
    assert (g.kind, g.white, g.black, g.fen, g.square, g.origin) == ("chess", "u1", "u2", CHESS_START, 0.12,
                                                                     (0.52, 0.52))
    assert spec.script == () and len(spec.objects) == 32
    assert parse_scene(tomllib.loads(dump_scene(spec))) == spec  # round trip


def test_the_defaults_players_square_and_a_centred_board(tmp_path):
    d = free()
    for key in ("white", "black", "square", "origin"):
        del d["game"][key]
    g = load_scene(write(tmp_path, d)).game
    assert (g.white, g.black, g.square) == ("u1", "u2", DEFAULT_SQUARE)
    assert g.origin == pytest.approx(((2.0 - 8 * DEFAULT_SQUARE) / 2,) * 2)
    assert g.centre(chess.E2) == pytest.approx((0.52 + 0.12 * 4.5, 0.52 + 0.12 * 1.5))
    assert g.square_at(g.centre(chess.H8)) == chess.H8 and g.square_at((0.5, 0.5)) is None


def test_one_user_may_play_both_sides(tmp_path):
    d = free()
    d["users"] = d["users"][:1]
    d["game"]["black"] = "u1"
    for o in d["objects"]:
        o["owner"] = "u1"
    g = load_scene(write(tmp_path, d)).game
    assert (g.white, g.black) == ("u1", "u1")


def test_a_start_position_of_its_own(tmp_path):
    d = free()
    d["game"]["fen"] = "4k3/8/8/8/8/8/4P3/4K3 w - - 0 1"
    keep = {"wKe1", "wPe2", "bKe8"}
    d["objects"] = [o for o in d["objects"] if o["id"] in keep]
    spec = load_scene(write(tmp_path, d))
    assert spec.game.fen == "4k3/8/8/8/8/8/4P3/4K3 w - - 0 1" and {o.id for o in spec.objects} == keep
    assert 'fen = "4k3/8/8/8/8/8/4P3/4K3 w - - 0 1"' in dump_scene(spec)
    assert "fen" not in dump_scene(load_scene(SCENES / "chess-free.toml"))  # the standard one is left unsaid


def _drop_game_keys(d, *keys):
    for k in keys:
        d["game"].pop(k, None)


BAD_GAMES = {
    "unknown_kind": (lambda d: d["game"].update(kind="go"), "game.kind", "chess"),
    "no_kind": (lambda d: d["game"].pop("kind"), "game.kind", "missing"),
    "unknown_key": (lambda d: d["game"].update(clock=300), "game.clock", "unknown key"),
    "unknown_white": (lambda d: d["game"].update(white="u9"), "game.white", "unknown user 'u9'"),
    "one_user_no_black": (lambda d: (d.update(users=d["users"][:1]), _drop_game_keys(d, "black")),
                          "game.black", "one user"),
    "bad_fen": (lambda d: d["game"].update(fen="rnbqkbnr/pppppppp/8"), "game.fen", "not a valid FEN"),
    "illegal_position": (lambda d: d["game"].update(fen="rnbqkbnr/pppppppp/8/8/8/8/PPPPPPPP/RNBQKKNR w - - 0 1"),
                         "game.fen", "not a legal chess position", "too many kings"),
    "over_already": (lambda d: d["game"].update(fen="7k/5QQ1/8/8/8/8/8/K7 b - - 0 1"), "game.fen",
                     "over already", "checkmate"),
    "square_too_big": (lambda d: d["game"].update(square=0.3), "game.square", "does not fit"),
    "square_not_positive": (lambda d: d["game"].update(square=0.0), "game.square", "greater than 0"),
    "board_off_the_table": (lambda d: d["game"].update(origin=[1.5, 0.52]), "game.origin", "runs off"),
    "origin_not_finite": (lambda d: d["game"].update(origin=[float("nan"), 0.5]), "game.origin[0]", "finite"),
    "object_off_the_board": (lambda d: d["objects"][0].update(position=[0.3, 0.3]), "objects[0].position",
                             "off the board"),
    "object_on_an_empty_square": (lambda d: d["objects"][8].update(position=[0.58, 0.94]), "objects[8].position",
                                  "a4", "empty"),
    "two_on_a_square": (lambda d: d["objects"][9].update(position=[0.59, 0.70]), "objects[9].position",
                        "with 'wPa2'"),
    "a_piece_without_object": (lambda d: d["objects"].pop(3), "game.fen", "no object stands on d1", "queen"),
    "wrong_owner": (lambda d: d["objects"][0].update(owner="u2"), "objects[0].owner", "owner is u1"),
    "a_script": (lambda d: d.update(script=[{"user": "u1", "object": "wPe2", "target": [1.06, 0.94]}]), "script",
                 "free mode"),
}


@pytest.mark.parametrize("case", sorted(BAD_GAMES))
def test_a_bad_game_is_refused_with_file_key_and_problem(tmp_path, case):
    edit, key, *fragments = BAD_GAMES[case]
    d = free()
    edit(d)
    refused(write(tmp_path, d), key, *fragments)


def test_the_cli_says_so_and_exits_2(tmp_path, capsys):
    d = free()
    d["game"]["white"] = "u9"
    path = write(tmp_path, d)
    assert pihr(["simulate", "--scene", str(path), "--seeds", "1", "--moves", "2", "--methods", "cc1",
                 "--workers", "1", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{path}: game.white: unknown user 'u9'" in err and "Traceback" not in err


def test_serve_refuses_a_game_scene_in_script_mode(tmp_path, capsys):
    code = pihr(["serve", "--scene", str(SCENES / "chess-free.toml"), "--db", str(tmp_path / "x.db"),
                 "--mode", "script", "--port", "1"])  # refused before it listens
    assert code == 2
    err = capsys.readouterr().err
    assert "free mode" in err and "--mode script" in err and "Traceback" not in err
    assert not (tmp_path / "x.db").exists()  # refused before any log is made


# --- the generator -------------------------------------------------------------------------------------

def _generated(capsys, *args: str) -> str:
    assert generate(list(args)) == 0
    return capsys.readouterr().out


def test_the_generator_writes_the_shipped_files(capsys):
    assert _generated(capsys) == (SCENES / "chess.toml").read_text(encoding="utf-8")  # today's scripted scene
    assert _generated(capsys, "--free") == (SCENES / "chess-free.toml").read_text(encoding="utf-8")


@pytest.mark.parametrize("square, origin", [(0.10, (0.5, 0.5)), (0.06, (0.2, 1.3)), (0.15, (0.05, 0.6)),
                                            (0.05, None)])
def test_a_generated_board_of_any_size_and_place_is_a_valid_scene(tmp_path, capsys, square, origin):
    args = ["--free", "--square", str(square)] + ([] if origin is None else ["--origin", *map(str, origin)])
    path = tmp_path / "my-chess.toml"
    path.write_text(_generated(capsys, *args), encoding="utf-8")
    spec = load_scene(path)  # a valid scene file: props on the table and apart, pieces on the board
    g = spec.game
    assert g.square == square
    if origin is not None:
        assert g.origin == origin
    assert len(spec.objects) == 32
    board = chess.Board()
    for o in spec.objects:  # each piece on its start square's centre, owned by its side's player
        sq = chess.parse_square(o.id[2:])
        assert o.position == g.centre(sq) and g.square_at(o.position) == sq
        assert board.piece_at(sq).symbol().upper() == o.id[1]
        assert o.owner == ("u1" if o.id[0] == "w" else "u2")
    lo, hi = g.origin, (g.origin[0] + 8 * square, g.origin[1] + 8 * square)
    w, h = spec.table.size
    for p in spec.props:  # on the table, and off the board
        half = 0.05
        assert half <= p.position[0] <= w - half and half <= p.position[1] <= h - half
        inside = lo[0] - half < p.position[0] < hi[0] + half and lo[1] - half < p.position[1] < hi[1] + half
        assert not inside, (p.id, p.position)


def test_a_board_that_does_not_fit_is_refused(capsys):
    assert generate(["--free", "--square", "0.3"]) == 2
    assert "runs off the 2 × 2 m table" in capsys.readouterr().err
    assert generate(["--free", "--square", "0.235", "--origin", "0.06", "0.06"]) == 2  # no room for the props
    assert "no room" in capsys.readouterr().err
    assert generate(["--free", "--fen", "8/8/8"]) == 2
    assert "not a valid FEN" in capsys.readouterr().err


def test_a_generated_game_from_a_position_of_its_own():
    spec = chess_free_scene(0.10, (0.4, 0.4), fen="r3k2r/8/8/8/8/8/8/R3K2R w KQkq - 0 1")
    assert sorted(o.id for o in spec.objects) == ["bKe8", "bRa8", "bRh8", "wKe1", "wRa1", "wRh1"]
    back = parse_scene(tomllib.loads(dump_scene(spec)), "generated.toml")
    assert back == spec and back.game.fen.startswith("r3k2r/")
