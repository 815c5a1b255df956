"""Load: 16 users at 120 Hz for 60 s against ``pihr serve`` (with its log): every pose answered
once and in order; the round trip and the server's memory printed. (``bench/soak.py`` is the
10-minute version.)"""

from __future__ import annotations

import asyncio
import os

from pihr.bench import soak

SECONDS = float(os.environ.get("PIHR_LOAD_SECONDS", "60"))


def test_sixteen_users_at_120_hz_every_pose_answered_once_in_order(report_figures):
    r = asyncio.run(soak.soak(16, SECONDS, 120.0, sample=5.0, warmup=10.0))
    report_figures("load", [
        f"{r['users']} users @ 120 Hz, {SECONDS:g} s, {r['sent']} poses: lost {r['lost']}, duplicated "
        f"{r['duplicates']}, out of order {r['reordered']}",
        f"round trip p50 {r['rtt']['p50_ms']:.3f} ms, p99 {r['rtt']['p99_ms']:.3f} ms, max {r['rtt']['max_ms']:.1f} ms",
        f"server memory {r['rss_growth_kb'] / 1024:+.2f} MB after warm-up (max {r['rss_max_kb'] / 1024:.1f} MB)"])
    assert r["sent"] >= 16 * 120 * SECONDS * 0.95  # the schedule was kept
    assert r["lost"] == r["duplicates"] == r["reordered"] == 0
    assert r["rtt"]["n"] == r["sent"]
    assert r["rss_growth_kb"] < 50 * 1024  # a leak of a pose's worth per pose would be far more
