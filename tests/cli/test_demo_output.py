"""What ``pihr demo`` prints: a line per move once it is done, with its pick and place resets and
the running total (fed known messages, no server); the summary without columns that stand empty."""

from __future__ import annotations

import re

from pihr.demo import MoveLines
from pihr.protocol import Phase, PlanMsg, StateMsg, TaskMsg, UserStatus
from pihr.server.study.simulator.table import format_table

ORIGIN = (0.0, 0.0, 0.0)
LINE = re.compile(r"move\s+(\d+)/(\d+)\s+(\w+)\s+(\w+)\s+prop (\w+)\s+to \(([\d.]+), ([\d.]+)\)\s+"
                  r"resets pick (\d) place (\d)\s+\(total\s+(\d+)\)\s+t\s+([\d.]+) s")


def task(move: int, obj: str) -> TaskMsg:
    return TaskMsg(object=obj, target=(1.0, 1.0, 0.0), move=move)


def plan(phase: str, obj: str, prop: str, reset: bool, to=(0.5, 0.25)) -> PlanMsg:
    return PlanMsg(phase=phase, object=obj, prop=prop, physical_target=(*to, 0.0), virtual_target=(*to, 0.0),
                   origin_real=ORIGIN, origin_virtual=ORIGIN, reset=reset, reset_point=ORIGIN)


def state(**moves: int) -> StateMsg:
    """``state`` with each user's count of moves done."""
    return StateMsg(props={}, objects={}, users={u: UserStatus(phase=Phase.IDLE, connected=True, hand_real=ORIGIN,
                                                               hand_virtual=ORIGIN, moves=n, resets=0, redirections=0)
                                                 for u, n in moves.items()})


def fields(line: str) -> tuple:
    m = LINE.search(line)
    assert m, line
    move, n, user, obj, prop, x, y, pick, place, total, t = m.groups()
    return int(move), int(n), user, obj, prop, float(x), float(y), int(pick), int(place), int(total), float(t)


def feed(lines: MoveLines, events) -> list[str]:
    out = [lines.feed(user, msg, t) for t, (user, msg) in enumerate(events)]
    return [line for line in out if line is not None]


def test_a_move_line_comes_when_the_move_is_done_with_both_resets_and_the_running_total():
    lines = MoveLines(4)
    events = [("u1", state(u1=0, u2=0)), ("u2", state(u1=0, u2=0)),
              ("u1", task(0, "wPe2")), ("u1", plan("pick", "wPe2", "R2", reset=True)),
              ("u1", plan("place", "wPe2", "R2", reset=True, to=(1.06, 0.94))),  # the old line came here
              ("u2", state(u1=1, u2=0)),  # u2 hears of u1's move: not its own, no line
              ("u1", state(u1=1, u2=0)),  # u1's move 1 is done: pick 1 + place 1
              ("u2", task(1, "bPe7")), ("u2", plan("pick", "bPe7", "R1", reset=False)),
              ("u2", plan("place", "bPe7", "R1", reset=True)),
              ("u2", state(u1=1, u2=1)),
              ("u1", task(2, "wNg1")), ("u1", plan("pick", "wNg1", "R3", reset=False)),
              ("u1", plan("place", "wNg1", "R3", reset=False)),
              ("u1", state(u1=2, u2=1))]
    out = feed(lines, events)
    got = [fields(line) for line in out]
    assert [(g[0], g[2], g[3], g[4], g[7], g[8], g[9]) for g in got] == [
        (1, "u1", "wPe2", "R2", 1, 1, 2), (2, "u2", "bPe7", "R1", 0, 1, 3), (3, "u1", "wNg1", "R3", 0, 0, 3)]
    assert got[0][5:7] == (1.06, 0.94) and got[0][1] == 4  # the place's target, of 4 moves
    assert got[0][10] == 6.0  # the time of the state that ended it (event 6), not of the place plan (4)
    total = 0
    for g in got:  # the total runs over the lines above it
        total += g[7] + g[8]
        assert g[9] == total


def test_the_next_task_before_the_state_that_ends_a_move_and_a_plan_sent_again():
    lines = MoveLines(3)
    events = [("u1", state(u1=0)),
              ("u1", task(0, "wPd2")), ("u1", plan("pick", "wPd2", "R1", reset=True)),
              ("u1", plan("pick", "wPd2", "R1", reset=True)),  # sent again on a reconnection: one reset
              ("u1", plan("place", "wPd2", "R1", reset=False)),
              ("u1", task(1, "wPd2")),  # the next move (the same piece) told before the state ending this one
              ("u1", state(u1=1)),
              ("u1", plan("pick", "wPd2", "R4", reset=True)), ("u1", plan("place", "wPd2", "R4", reset=True)),
              ("u1", state(u1=2))]
    got = [fields(line) for line in feed(lines, events)]
    assert [(g[0], g[4], g[7], g[8], g[9]) for g in got] == [(1, "R1", 1, 0, 1), (2, "R4", 1, 1, 3)]


def test_moves_whose_end_no_state_told_are_printed_at_the_end():
    lines = MoveLines(2)
    assert feed(lines, [("u1", state(u1=0)), ("u1", task(0, "a")), ("u1", plan("pick", "a", "R1", True)),
                        ("u1", plan("place", "a", "R1", False)), ("u2", state(u2=0)), ("u2", task(1, "b")),
                        ("u2", plan("pick", "b", "R2", False))]) == []
    last = [fields(line) for line in lines.finish(9.0)]
    assert [(g[0], g[2], g[7], g[8], g[9], g[10]) for g in last] == [(1, "u1", 1, 0, 1, 9.0)]  # u2's never placed
    assert lines.finish(10.0) == []


def runs(conditions: dict[str, list[float]]) -> list[dict]:
    return [{"method": m, "seed": s, "reset_rate": v, "hand_distance_per_move_m": 2.0 + v,
             "completion_time_s": 100.0 + 10 * v, "post_reset_over_threshold_rate": v / 2}
            for m, vals in conditions.items() for s, v in enumerate(vals)]


def test_the_summary_hides_the_comparison_columns_when_nothing_is_compared():
    for empty in (runs({"pihr (wire)": [0.3], "pihr (sim)": [0.3], "cc1 (sim)": [0.4]}),  # one seed: the demo
                  runs({"pihr": [0.2, 0.3, 0.4]})):  # a single condition
        table = format_table(empty, title="t")
        for column in ("reduction", "Cohen d", "effect", " p "):
            assert column not in table, (column, table)
        headers = [ln for ln in table.splitlines() if "condition" in ln]
        assert len(headers) == 4 and all(h.split() == ["condition", "mean", "±", "sd"] for h in headers)
        assert "Reset rate" in table and all(m in table for m in {r["method"] for r in empty})
        assert all(len(ln) == len(ln.rstrip()) for ln in table.splitlines())  # no blank cells left behind


def test_the_summary_with_comparisons_has_every_column():
    compared = runs({"pihr": [0.2, 0.3, 0.4], "cc1": [0.4, 0.4, 0.5], "cc2": [0.9, 1.0, 0.95]})
    table = format_table(compared, title="known")
    assert "reduction" in table and "Cohen d" in table and "30.8%" in table
