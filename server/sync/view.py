"""What the experimenter's live view shows, as plain JSON: read from the session, never written.

Pure: a session in, a dict out. The app sends it to viewer connections whenever it changes
(``app.create_app``); the page (``server/net/static/view.html``) draws it to scale.
"""

from __future__ import annotations

import math

import numpy as np

from pihr.server.session import Session

PALETTE = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#17becf", "#8c564b", "#e377c2")


def _xy(p) -> list[float] | None:
    if p is None:
        return None
    a = np.asarray(p, dtype=float).reshape(-1)
    return [round(float(a[0]), 5), round(float(a[1]), 5)]


def _num(x) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else round(float(x), 5)


def view_state(session: Session, connected: set[str] | None = None, *, participant: str | None = None) -> dict:
    """The table, props, objects (by owner), each user's hands, plan, reset prompt and figures
    (with the resets still over the thresholds from the reset point, docs/design.md §4), the session's
    method, strategy, mode, thresholds and translation rule, the participant it is run for, whether it
    is finished (every scripted move done: the page then stops saying "live"), and the last
    placement's candidates with the planner's scores (its "why"), and the game the session follows, if any
    (``game``: its status as ``state`` gives it, the board's geometry and each piece's kind)."""
    spec, scene = session.spec, session.scene
    th = spec.thresholds
    users = list(session.users.values())
    colour = {u.id: PALETTE[i % len(PALETTE)] for i, u in enumerate(users)}
    planner = session.planner
    sizes = scene.sizes(planner.settings.footprint)
    metrics = session.metrics()
    out_users = []
    for u in users:
        plan = None
        if u.plan is not None and u.phase.plan is not None:  # a plan under way (not holding, idle or returning)
            d = u.plan
            plan = {"phase": u.phase.plan, "prop": spec.props[d.prop].id,
                    "object": spec.objects[d.obj].id, "origin_real": _xy(d.origin_real),
                    "origin_virtual": _xy(d.origin_virtual), "physical_target": _xy(d.location),
                    "virtual_target": _xy(d.virtual_target), "reset": bool(d.needs_reset),
                    "theta": _num(d.theta), "gain": _num(d.gain)}
        m = metrics["users"][u.id]
        out_users.append({
            "id": u.id, "colour": colour[u.id], "phase": u.phase, "connected": connected is None or u.id in connected,
            "hand_real": _xy(u.hand_real), "hand_virtual": _xy(u.hand_virtual),
            "reset_point": _xy(u.reset_point), "rest_point": _xy(u.rest_point),
            "reset_prompt": u.phase.is_reset, "plan": plan,
            "figures": {"moves": m["moves"], "redirections": m["redirections"], "resets": m["resets"],
                        "reset_rate": round(m["reset_rate"], 4),
                        "post_reset_over_threshold": m["post_reset_over_threshold"],
                        "post_reset_over_threshold_rate": round(m["post_reset_over_threshold_rate"], 4),
                        "hand_distance_per_move_m": round(m["hand_distance_per_move_m"], 4)}})
    last = session.last_place
    candidates = None
    if last is not None and last.candidates is not None and len(last.candidates):
        score = last.importance if last.importance is not None and len(last.importance) == len(last.candidates) else None
        candidates = {"user": session.last_place_user, "prop": spec.props[last.prop].id,
                      "object": spec.objects[last.obj].id, "method": last.method,
                      "points": [_xy(c) for c in last.candidates],
                      "score": None if score is None else [_num(x) for x in score],
                      "score_name": "proxy importance I (higher is better)" if score is not None else None,
                      "chosen": _xy(last.location)}
    return {
        "type": "view",
        "scene": spec.name, "method": planner.name + (" (reset-aware)" if planner.settings.reset_aware else ""),
        "strategy": session.config.strategy, "mode": session.config.mode, "participant": participant,
        "finished": bool(session.done),
        "table": {"origin": _xy(scene.table.lo), "size": [float(scene.table.size[0]), float(scene.table.size[1])]},
        "props": [{"id": p.id, "position": _xy(scene.props[i]), "size": float(sizes[i]),
                   "held_by": session.held.get(i)} for i, p in enumerate(spec.props)],
        "objects": [{"id": o.id, "position": _xy(scene.objects[i]), "owner": o.owner,
                     "colour": colour.get(o.owner, "#555555"), "removed": i in session.removed}
                    for i, o in enumerate(spec.objects)],
        "users": out_users,
        "candidates": candidates,
        "figures": {"moves": metrics["moves"], "redirections": metrics["redirections"], "resets": metrics["resets"],
                    "reset_rate": round(metrics["reset_rate"], 4),
                    "post_reset_over_threshold": metrics["post_reset_over_threshold"],
                    "post_reset_over_threshold_rate": round(metrics["post_reset_over_threshold_rate"], 4),
                    "reset_rate_gap": round(metrics["reset_rate_gap"], 4), "cursor": session.cursor,
                    "script": len(spec.script), "done": session.done},
        "thresholds": {"angular_deg": float(th.angular_deg), "translation": float(th.translation),
                       "name": th.name, "translation_rule": th.translation_rule},
        "game": _game(session),
    }


def _game(session: Session) -> dict | None:
    """The game for the page: its status, who plays which side, where the board is, the pieces' kinds."""
    game = session.game
    if game is None:
        return None
    g = session.spec.game
    return {**game.status(), "white": g.white, "black": g.black, "square": float(g.square),
            "origin": _xy(g.origin), "kinds": dict(game.kinds)}
