"""``pihr report --questionnaire FILE.csv``: the paper's subjective measures (its Figs. 9–10).

One CSV row per participant and condition (docs/questionnaire-template.csv): NASA-TLX's six raw
scales, 0–100, lower is better (workload), and the paper's six usability items, 1–7 Likert, higher
is better. ``performance`` is read as on the NASA-TLX sheet, 0 = perfect and 100 = failure, so
lower is better like the other five and nothing is complemented by default; a form that reads the
other way, or a negatively worded usability item, is named with ``--complement`` and read as
100 − x (a scale) or 8 − x (an item). The raw TLX is the mean of the six scales, after that.

The file is checked whole before anything is analysed: a missing column, a value that is not a
number in range, a participant twice in one condition or missing one is a one-line
``QuestionnaireError`` naming the file, the row (the file's line number, as an editor or a
spreadsheet shows it) and the column. Analysis: ``analysis.within`` per measure, the TLX scales
with tests chosen by Shapiro–Wilk, the Likert items always non-parametric (ordinal).
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from pihr.server.study.analysis import within
from pihr.server.study.report import TEXT_MAX, ReportError

TLX = {"mental": "Mental demand", "physical": "Physical demand", "temporal": "Temporal demand",
       "performance": "Performance (0 = perfect)", "effort": "Effort", "frustration": "Frustration"}
USABILITY = {"intuitiveness": "Intuitiveness", "efficiency": "Efficiency", "accuracy": "Accuracy",
             "naturalness": "Naturalness", "satisfaction": "Satisfaction", "easiness": "Easiness"}
COLUMNS = ("participant", "condition", *TLX, *USABILITY)
TLX_RANGE = (0.0, 100.0)
LIKERT_RANGE = (1, 7)
RAW_TLX = "tlx_raw"
"""The raw (unweighted) NASA-TLX: the mean of the six scales."""
MAX_ROWS = 100_000
"""Most answer rows a file may have (a study has tens)."""


class QuestionnaireError(ReportError):
    """A questionnaire file that cannot be analysed, in one line naming the file, row and column."""


def complement(name: str, x: float) -> float:
    """A negatively read answer turned round: 100 − x on a TLX scale, 8 − x on a 1–7 item."""
    return TLX_RANGE[1] - x if name in TLX else LIKERT_RANGE[0] + LIKERT_RANGE[1] - x


def _value(path: Path, line: int, col: str, text: str) -> float:
    where = f"{path}: row {line}, column {col}"
    text = text.strip()
    if not text:
        raise QuestionnaireError(f"{where}: empty")
    try:
        x = float(text)
    except ValueError:
        raise QuestionnaireError(f"{where}: {text[:40]!r} is not a number") from None
    if col in TLX:
        lo, hi = TLX_RANGE
        if not (math.isfinite(x) and lo <= x <= hi):
            raise QuestionnaireError(f"{where}: {text[:40]} is out of range {lo:g}–{hi:g} (NASA-TLX raw scale)")
        return x
    lo, hi = LIKERT_RANGE
    if not (math.isfinite(x) and x == int(x) and lo <= x <= hi):
        raise QuestionnaireError(f"{where}: {text[:40]} is not an integer {lo}–{hi} (Likert item)")
    return x


def read(path: str | Path, complemented=()) -> dict:
    """The checked answers: ``frame`` (participant, condition, the twelve measures, ``tlx_raw``),
    the conditions in the file's order, the participants, and what was complemented."""
    import pandas as pd
    path = Path(path)
    complemented = list(dict.fromkeys(complemented))
    for name in complemented:
        if name not in TLX and name not in USABILITY:
            raise QuestionnaireError(f"--complement {name!r}: not a questionnaire scale or item "
                                     f"({', '.join((*TLX, *USABILITY))})")
    try:
        f = path.open(encoding="utf-8-sig", newline="")
    except OSError as e:
        raise QuestionnaireError(f"{path}: cannot be read ({e.strerror or e})") from None
    header: list[str] | None = None
    header_line = 0
    rows: list[dict] = []
    seen: dict[tuple[str, str], int] = {}
    try:
        with f:
            reader = csv.reader(f)
            for cells in reader:
                line = reader.line_num
                if not any(c.strip() for c in cells) or cells[0].lstrip().startswith("#"):
                    continue  # blank rows and comments (the template's header comment)
                if header is None:
                    header, header_line = [c.strip().lower() for c in cells], line
                    for i, h in enumerate(header):
                        if h and h in header[:i]:
                            raise QuestionnaireError(f"{path}: row {line}, column {h}: twice in the header")
                    for col in COLUMNS:
                        if col not in header:
                            raise QuestionnaireError(f"{path}: row {line} (header): no column {col!r} "
                                                     "(see docs/questionnaire-template.csv)")
                    continue
                if len(cells) < len(header) or any(c.strip() for c in cells[len(header):]):
                    raise QuestionnaireError(f"{path}: row {line}: {len(cells)} cells, the header (row "
                                             f"{header_line}) has {len(header)}")
                if len(rows) >= MAX_ROWS:
                    raise QuestionnaireError(f"{path}: row {line}: more than {MAX_ROWS} rows of answers")
                cell = dict(zip(header, cells))
                row: dict = {"line": line}
                for col in ("participant", "condition"):
                    v = cell[col].strip()
                    if not v or len(v) > TEXT_MAX:
                        raise QuestionnaireError(f"{path}: row {line}, column {col}: not a name of 1 to "
                                                 f"{TEXT_MAX} characters")
                    row[col] = v
                key = (row["participant"], row["condition"])
                if key in seen:
                    raise QuestionnaireError(f"{path}: row {line}, column condition: participant {key[0]!r} has "
                                             f"condition {key[1]!r} already (row {seen[key]})")
                seen[key] = line
                for col in (*TLX, *USABILITY):
                    x = _value(path, line, col, cell[col])
                    row[col] = complement(col, x) if col in complemented else x
                rows.append(row)
    except UnicodeDecodeError:
        raise QuestionnaireError(f"{path}: not UTF-8 text (save it as CSV UTF-8)") from None
    except csv.Error as e:
        raise QuestionnaireError(f"{path}: not CSV ({e})") from None
    if header is None or not rows:
        raise QuestionnaireError(f"{path}: no rows of answers (see docs/questionnaire-template.csv)")
    conditions = list(dict.fromkeys(r["condition"] for r in rows))
    participants = list(dict.fromkeys(r["participant"] for r in rows))
    for p in participants:
        mine = [r for r in rows if r["participant"] == p]
        missing = [c for c in conditions if c not in {r["condition"] for r in mine}]
        if missing:
            lines = ", ".join(str(r["line"]) for r in mine)
            raise QuestionnaireError(f"{path}: row{'s' if len(mine) > 1 else ''} {lines}, column condition: "
                                     f"participant {p!r} has no row for {', '.join(map(repr, missing))} "
                                     f"(every participant answers for every condition: {', '.join(conditions)})")
    df = pd.DataFrame(rows).drop(columns="line")
    df[RAW_TLX] = df[list(TLX)].mean(axis=1)
    return {"file": str(path), "frame": df, "conditions": conditions, "participants": participants,
            "complemented": complemented}


def titles() -> dict[str, tuple[str, str]]:
    """Each measure's (title, group): the six scales and the raw TLX, then the six items."""
    out = {k: (f"NASA-TLX: {v}", "tlx") for k, v in TLX.items()}
    out[RAW_TLX] = ("NASA-TLX: raw TLX (mean of the six)", "tlx")
    out.update({k: (f"Usability: {v}", "usability") for k, v in USABILITY.items()})
    return out


def analyse(q: dict, *, reference: str | None = None, drop_outliers: bool = False, tests: str = "auto") -> dict:
    """Every measure through ``analysis.within``, paired by participant; the Likert items ordinal."""
    conditions = q["conditions"]
    if reference is None or reference not in conditions:
        if reference is not None and len(conditions) > 1:
            raise QuestionnaireError(f"--against {reference!r}: no such condition in {q['file']} "
                                     f"(conditions: {', '.join(conditions)})")
        reference = conditions[0]
    df = q["frame"].rename(columns={"participant": "subject"})
    out = {"file": q["file"], "conditions": conditions, "reference": reference, "participants": len(q["participants"]),
           "complemented": q["complemented"], "measures": {},
           "note": "one condition: no comparison" if len(conditions) == 1 else None}
    for name, (title, group) in titles().items():
        mode = "ordinal" if group == "usability" else tests
        out["measures"][name] = {"title": title, "group": group,
                                 **within(df, name, conditions, reference, tests=mode, drop_outliers=drop_outliers,
                                          ratio=False)}
    return out


def markdown(r: dict, drop_outliers: bool = False) -> list[str]:
    from pihr.server.study.report import _md, measure_md
    comp = ", ".join(r["complemented"]) or "none"
    lines = [f"## Questionnaires ({_md(r['file'])})", "",
             (f"{r['participants']} participants; conditions: {', '.join(map(_md, r['conditions']))}; reference: "
             f"{_md(r['reference'])}. NASA-TLX raw scales 0–100, lower is better (performance as on the NASA "
             "sheet: 0 = perfect, 100 = failure); raw TLX = the mean of the six. Usability items 1–7, higher is "
             f"better, ordinal: Friedman and Wilcoxon signed-rank tests. Complemented (--complement): {comp}."), ""]
    if r["note"]:
        lines += [f"{r['note']}.", ""]
    for m in r["measures"].values():
        lines += measure_md(m, 1 if m["group"] == "tlx" else 2, drop_outliers=drop_outliers, quiet=r["note"])
    for stem in r.get("figures", []):
        lines += [f"![{stem}]({stem}.png)", ""]
    return lines


def figures(q: dict, r: dict, out: Path) -> list[str]:
    """Box plots per condition of the TLX scales and the raw TLX (the paper's Fig. 9), and the
    usability items as grouped box plots, one colour per condition (its Fig. 10): PNG and SVG."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from pihr.server.study.report import save
    df, conditions = q["frame"], q["conditions"]
    names = []
    tlx = [*TLX, RAW_TLX]
    fig, axes = plt.subplots(1, len(tlx), figsize=(2.3 * len(tlx), 3.6), dpi=110, sharey=True, squeeze=False)
    for ax, name in zip(axes[0], tlx):
        ax.boxplot([df.loc[df.condition == c, name].to_numpy() for c in conditions], tick_labels=conditions,
                   showmeans=True, whis=1.5)
        ax.set_title(r["measures"][name]["title"].removeprefix("NASA-TLX: "), fontsize=9)
        ax.set_ylim(-3, 103)
        ax.grid(axis="y", alpha=0.3)
        ax.tick_params(axis="x", labelrotation=30, labelsize=8)
    axes[0][0].set_ylabel("NASA-TLX (0–100, lower is better)")
    fig.tight_layout()
    names += save(fig, out / "questionnaire-tlx")
    plt.close(fig)
    items = list(USABILITY)
    k = len(conditions)
    width = 0.8 / k
    fig, ax = plt.subplots(figsize=(max(7.0, 1.2 * len(items) * max(1, k / 2)), 3.8), dpi=110)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for j, c in enumerate(conditions):
        pos = np.arange(len(items)) + (j - (k - 1) / 2) * width
        colour = colours[j % len(colours)]
        ax.boxplot([df.loc[df.condition == c, i].to_numpy() for i in items], positions=pos, widths=width * 0.9,
                   patch_artist=True, whis=1.5, showmeans=True, manage_ticks=False,
                   boxprops={"facecolor": colour, "alpha": 0.55}, medianprops={"color": "black"})
        ax.plot([], [], "s", color=colour, alpha=0.55, label=c)
    ax.set_xticks(np.arange(len(items)), [USABILITY[i] for i in items], fontsize=9)
    ax.set_ylim(0.5, 7.5)
    ax.set_ylabel("1–7, higher is better")
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=8, ncols=min(k, 4), loc="lower center", bbox_to_anchor=(0.5, 1.0), frameon=False)
    fig.tight_layout()
    names += save(fig, out / "questionnaire-usability")
    plt.close(fig)
    r["figures"] = ["questionnaire-tlx", "questionnaire-usability"]
    return names
