"""The experiment report: every case's metrics next to what the thesis reported.

``report.md`` (tables and figure links) and ``report.html`` (the same, figures inline),
written from the metrics of a suite run; every number is a measurement of that run.
"""

from __future__ import annotations

import base64
import html
import platform
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from mmteleop.experiments.case7 import THESIS_TIMES

#: What the thesis reports for each case (chapter 7, docs/thesis.md, "Known results").
THESIS = {
    "case1": "tracks, no overshoot, small lag",
    "case2": "stable, response 2-3 s late, almost no overshoot",
    "case3": "stable, damped and delayed, high-frequency low-amplitude ripple",
    "case4": "stable, smooth switching, small overshoot, slow",
    "case5": "stable, smooth switching, some overshoot, quite slow",
    "case6": "stable, small overshoot, ripple; manipulability kept high",
}


def _num(v: Any, fmt: str = "{:.3f}") -> str:
    if v is None:
        return "-"
    try:
        return fmt.format(v)
    except (TypeError, ValueError):
        return str(v)


def _max_axis(d: Mapping[str, Any] | None) -> float | None:
    if not d:
        return None
    vals = [v for k, v in d.items() if k in ("x", "y", "z") and v is not None]
    return max(vals) if vals else None


def case_of(name: str, m: Mapping[str, Any]) -> str:
    """The thesis case a run belongs to: its recorded ``case``, else its name's prefix."""
    case = m["run"].get("case")
    if case:
        return str(case)
    known = [c for c in (*THESIS, "case7") if name.startswith(c)]
    return max(known, key=len) if known else name


def setup_cells(m: Mapping[str, Any]) -> list[str]:
    """Method, delay, policy and gains of a run (``metrics.json`` ``run.setup``)."""
    st = m["run"].get("setup")
    if not st:
        return ["-"] * 4
    delay = f"{st['delay']:g}" + (f"+U(0,{st['jitter']:g})" if st.get("jitter") else "")
    if st.get("delay_mode") == "both":
        delay += " both ways"
    return [str(st["method"]), delay, str(st["policy"]), f"{st['k3']:g} / {st['k4']:g}"]


SETUP_HEAD = ["method", "delay [s]", "policy", "k3 / k4"]


def summary_rows(metrics: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """One row per predefined-input run: the main table."""
    rows = []
    for name, m in metrics.items():
        if "task" in m:
            continue
        case = case_of(name, m)
        rows.append(
            [
                name,
                *setup_cells(m),
                m["stability"]["label"],
                _num(m["rmse"]["norm"]),
                _num(m["lag"]["combined"], "{:.2f}"),
                _num(_max_axis(m.get("peak_overshoot")), "{:.2f}"),
                _num(m["steady_state_error"]["norm"], "{:.4f}"),
                _num(m["force_ripple"]["combined"], "{:.4f}"),
                _num(m["manipulability"]["min"], "{:.4f}"),
                _num(m["manipulability"]["time_below_delta_l"], "{:.2f}"),
                _num(m["base_moving_time"], "{:.1f}"),
                str(m["base_switches"]["count"]),
                _num(m["base_switches"]["max_velocity_jump"], "{:.3f}"),
                _num(m["run"].get("real_time_factor"), "{:.1f}"),
                THESIS.get(case, ""),
            ]
        )
    return rows


SUMMARY_HEAD = [
    "run",
    *SETUP_HEAD,
    "verdict",
    "RMSE [m]",
    "lag [s]",
    "overshoot",
    "steady err [m]",
    "ripple [N]",
    "min P_a",
    "P_a<δl [s]",
    "base moving [s]",
    "switches",
    "max Δv at switch [m/s]",
    "RTF",
    "thesis reports",
]


def policy_rows(metrics: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """Thesis vs ordered delivery on cases 3 and 6: ripple and tracking."""
    rows = []
    for case in ("case3", "case6"):
        a, b = metrics.get(case), metrics.get(f"{case}_ordered")
        if a is None or b is None:
            continue
        ra, rb = a["force_ripple"]["combined"], b["force_ripple"]["combined"]
        change = None if not ra else 100.0 * (rb - ra) / ra
        rows.append(
            [
                case,
                _num(ra, "{:.4f}"),
                _num(rb, "{:.4f}"),
                _num(change, "{:+.0f} %"),
                _num(a["rmse"]["norm"]),
                _num(b["rmse"]["norm"]),
                a["stability"]["label"],
                b["stability"]["label"],
            ]
        )
    return rows


POLICY_HEAD = [
    "case",
    "ripple thesis [N]",
    "ripple ordered [N]",
    "change",
    "RMSE thesis [m]",
    "RMSE ordered [m]",
    "verdict thesis",
    "verdict ordered",
]


def task_rows(metrics: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """Case 7: the simulated operators next to the thesis' people."""
    rows = []
    for name, m in metrics.items():
        task = m.get("task")
        if not task:
            continue
        op = task.get("operator")
        done = task.get("completed", task["completion_time"] is not None)
        rows.append(
            [
                name,
                *setup_cells(m),
                _num(task["completion_time"], "{:.1f}") if done else "not completed",
                _num(task.get("distance_at_completion"), "{:.3f}"),
                _num(THESIS_TIMES.get(op) if op else None, "{:.0f}"),
                _num(task["path_ratio"], "{:.2f}"),
                str(task["reclutches"]),
                _num(task["final_distance"], "{:.3f}"),
                _num(task["base_travel"], "{:.2f}"),
                m["stability"]["label"],
            ]
        )
    return rows


TASK_HEAD = [
    "run",
    *SETUP_HEAD,
    "completion [s]",
    "distance at done [m]",
    "thesis [s]",
    "path / straight",
    "re-clutches",
    "final distance [m]",
    "base travel [m]",
    "verdict",
]


def method_rows(metrics: Mapping[str, Mapping[str, Any]]) -> list[list[str]]:
    """The same case under two slave methods, side by side (``experiments --methods``).

    A pair is two runs of one case that differ in ``run.setup.method``; the first method
    run under the case's own name is the left column.
    """
    rows = []
    for name, a in metrics.items():
        sa = a["run"].get("setup") or {}
        for other, b in metrics.items():
            sb = b["run"].get("setup") or {}
            if other != f"{name}_{sb.get('method')}" or sb.get("method") == sa.get("method"):
                continue
            pair = []
            for m in (a, b):
                pair.append(
                    [
                        m["stability"]["label"],
                        _num(_max_axis(m.get("peak_overshoot")), "{:.3f}"),
                        _num(m["rmse"]["norm"]),
                        _num(m["manipulability"]["min"], "{:.4f}"),
                        _num(m["manipulability"]["time_below_delta_l"], "{:.2f}"),
                    ]
                )
            cells = [f"{x} / {y}" for x, y in zip(*pair, strict=True)]
            rows.append([name, f"{sa.get('method')} / {sb.get('method')}", *cells])
    return rows


METHOD_HEAD = [
    "case",
    "methods",
    "verdict",
    "peak overshoot [m]",
    "RMSE [m]",
    "min P_a",
    "P_a<δl [s]",
]


def markdown_table(head: list[str], rows: list[list[str]]) -> str:
    """A GitHub-style table."""
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def write_report(out: Path, metrics: Mapping[str, Mapping[str, Any]], wall: float, plant: str) -> Path:
    """Write ``report.md`` and ``report.html`` into ``out``; returns the markdown path."""
    intro = (
        f"Suite of {len(metrics)} runs on the {plant} plant, {wall:.1f} s wall time on "
        f"{platform.machine()} ({platform.python_implementation()} {platform.python_version()}). "
        "Every number is a measurement of this run; metrics are defined in docs/metrics.md. "
        "Overshoot is how far the measured change swings past the desired extremes, as a "
        "fraction of the desired range; RTF is the real-time factor of the run alone."
    )
    sections: list[tuple[str, list[str], list[list[str]]]] = [
        ("Cases 1-6: predefined inputs (thesis 7.3.1, 7.3.2)", SUMMARY_HEAD, summary_rows(metrics)),
        ("Slave methods side by side (experiments --methods)", METHOD_HEAD, method_rows(metrics)),
        (
            "Channel policy: thesis look-up vs ordered delivery (the ripple of 7.3.1)",
            POLICY_HEAD,
            policy_rows(metrics),
        ),
        (
            "Case 7: simulated operators to the top of the cylinder (thesis 7.3.3)",
            TASK_HEAD,
            task_rows(metrics),
        ),
    ]
    not_done = [
        f"- {name}: {m['task'].get('status', 'not completed')}"
        for name, m in metrics.items()
        if m.get("task") and not m["task"].get("completed", True)
    ]
    md = ["# mmteleop experiment report", "", intro, ""]
    for title, head, rows in sections:
        if rows:
            md += [f"## {title}", "", markdown_table(head, rows), ""]
    if not_done:
        md += ["Runs whose task did not complete (docs/case7.md, the completion rule):", "", *not_done, ""]
    md += ["## Figures", ""]
    for name, m in metrics.items():
        figs = [f for k, f in m["run"].get("files", {}).items() if f.endswith(".png")]
        md.append(f"- {name}: " + ", ".join(f"[{f}]({name}/{f})" for f in figs))
    path = out / "report.md"
    path.write_text("\n".join(md) + "\n")
    _write_html(out, intro, sections, metrics)
    return path


def _write_html(
    out: Path,
    intro: str,
    sections: list[tuple[str, list[str], list[list[str]]]],
    metrics: Mapping[str, Mapping[str, Any]],
) -> None:
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>mmteleop experiment report</title>",
        "<style>body{font-family:sans-serif;max-width:1400px;margin:auto}"
        "table{border-collapse:collapse;font-size:13px}td,th{border:1px solid #bbb;padding:3px 6px}"
        "img{max-width:680px;margin:4px}</style></head><body>",
        "<h1>mmteleop experiment report</h1>",
        f"<p>{html.escape(intro)}</p>",
    ]
    for title, head, rows in sections:
        if not rows:
            continue
        parts.append(f"<h2>{html.escape(title)}</h2><table><tr>")
        parts += [f"<th>{html.escape(h)}</th>" for h in head]
        parts.append("</tr>")
        for r in rows:
            parts.append("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in r) + "</tr>")
        parts.append("</table>")
    parts.append("<h2>Figures</h2>")
    for name, m in metrics.items():
        parts.append(f"<h3>{html.escape(name)}</h3>")
        for f in m["run"].get("files", {}).values():
            p = out / name / f
            if f.endswith(".png") and p.is_file():
                b64 = base64.b64encode(p.read_bytes()).decode()
                parts.append(f"<img alt='{html.escape(f)}' src='data:image/png;base64,{b64}'>")
    parts.append("</body></html>")
    (out / "report.html").write_text("\n".join(parts))
