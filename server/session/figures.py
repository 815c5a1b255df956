"""A session's figures from each user's counters: one rule for the live session, the simulator's
runs and a session log read back (``pihr export``, ``pihr report``)."""

from __future__ import annotations


def new_stats() -> dict:
    """A user's counters at the start of a session."""
    return {"moves": 0, "redirections": 0, "resets": 0, "post_reset_over": 0, "hand_distance": 0.0,
            "first_t": None, "last_t": None}


def _ratio(a: float, b: float) -> float:
    return a / b if b else 0.0


def user_figures(s: dict) -> dict:
    """One user's figures from its counters (a log written before a counter existed counts it 0)."""
    over = s.get("post_reset_over", 0)
    return {
        "moves": s["moves"], "redirections": s["redirections"], "resets": s["resets"],
        "reset_rate": _ratio(s["resets"], s["redirections"]),
        "hand_distance_m": s["hand_distance"],
        "hand_distance_per_move_m": _ratio(s["hand_distance"], s["moves"]),
        "post_reset_over_threshold": over,
        "post_reset_over_threshold_rate": _ratio(over, s["resets"]),
    }


def stats_metrics(stats: dict[str, dict]) -> dict:
    """The session's figures: per user, the totals, and the fairness figure ``reset_rate_gap``
    (the largest user's reset rate minus the smallest; 0 with one user; docs/design.md §8).
    ``post_reset_over_threshold_rate`` is over resets: the share of resets after which the warp
    from the reset point is still over the thresholds (docs/design.md §4)."""
    per_user = {uid: user_figures(s) for uid, s in stats.items()}
    total = {k: sum(u[k] for u in per_user.values())
             for k in ("moves", "redirections", "resets", "hand_distance_m", "post_reset_over_threshold")}
    rates = [u["reset_rate"] for u in per_user.values()]
    firsts = [s["first_t"] for s in stats.values() if s["first_t"] is not None]
    lasts = [s["last_t"] for s in stats.values() if s["last_t"] is not None]
    return {
        "users": per_user,
        "moves": total["moves"], "redirections": total["redirections"], "resets": total["resets"],
        "reset_rate": _ratio(total["resets"], total["redirections"]),
        "hand_distance_per_move_m": _ratio(total["hand_distance_m"], total["moves"]),
        "hand_distance_per_redirection_m": _ratio(total["hand_distance_m"], total["redirections"]),
        "completion_time_s": (max(lasts) - min(firsts)) if firsts and lasts else 0.0,
        "post_reset_over_threshold": total["post_reset_over_threshold"],
        "post_reset_over_threshold_rate": _ratio(total["post_reset_over_threshold"], total["resets"]),
        "reset_rate_gap": (max(rates) - min(rates)) if rates else 0.0,
    }
