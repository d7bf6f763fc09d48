"""``RUN/report.json``, a self-contained ``RUN/report.html`` (inline SVG plots, no external files
except the optional ``replay.mp4`` next to it) and the plain-text table ``check`` prints. Both files
are written atomically (temporary name + rename).

A check that was not evaluated (``status`` ``"not_evaluated"``, see :mod:`.checks`) is shown as
NOT EVALUATED with its reason in the table and the page, and the verdict line names those checks:
it is never shown as PASS.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path

from anchorhoi_sim.run_dir import REPLAY_VIDEO, REPORT_HTML, REPORT_JSON, write_atomic

_COLORS = ("#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2", "#17becf")


def _finite(v) -> bool:
    return v is not None and isinstance(v, (int, float)) and math.isfinite(v)


def svg_plot(series: dict[str, list], title: str, ylabel: str, fps: float, threshold: float | None = None,
             width: int = 640, height: int = 220, x: list[float] | None = None) -> str:
    """An inline SVG line plot of ``{label: per-frame values}`` against time (s); ``None`` gaps skip."""
    pad_l, pad_r, pad_t, pad_b = 56, 12, 24, 34
    vals = [v for ys in series.values() for v in ys if _finite(v)]
    if threshold is not None:
        vals.append(threshold)
    lo, hi = (min(vals), max(vals)) if vals else (0.0, 1.0)
    lo = min(lo, 0.0)
    if hi - lo < 1e-12:
        hi = lo + 1.0
    n = max((len(ys) for ys in series.values()), default=1)
    xs_all = x if x is not None else [i / fps for i in range(n)]
    x0, x1 = (min(xs_all), max(xs_all)) if xs_all else (0.0, 1.0)
    if x1 - x0 < 1e-12:
        x1 = x0 + 1.0
    W, H = width - pad_l - pad_r, height - pad_t - pad_b

    def px(xv: float) -> float:
        return pad_l + (xv - x0) / (x1 - x0) * W

    def py(yv: float) -> float:
        return pad_t + (1.0 - (yv - lo) / (hi - lo)) * H

    out = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" '
           f'viewBox="0 0 {width} {height}" font-family="sans-serif" font-size="11">',
           f'<text x="{pad_l}" y="15" font-weight="bold">{html.escape(title)}</text>',
           f'<rect x="{pad_l}" y="{pad_t}" width="{W}" height="{H}" fill="#fafafa" stroke="#999"/>']
    for k in range(5):
        yv = lo + (hi - lo) * k / 4
        out.append(f'<line x1="{pad_l}" x2="{pad_l + W}" y1="{py(yv):.1f}" y2="{py(yv):.1f}" stroke="#e3e3e3"/>')
        out.append(f'<text x="{pad_l - 4}" y="{py(yv) + 4:.1f}" text-anchor="end">{yv:.3g}</text>')
    for k in range(5):
        xv = x0 + (x1 - x0) * k / 4
        out.append(f'<text x="{px(xv):.1f}" y="{pad_t + H + 14}" text-anchor="middle">{xv:.2f}</text>')
    out.append(f'<text x="{pad_l + W / 2}" y="{height - 4}" text-anchor="middle">time (s)</text>')
    out.append(f'<text x="12" y="{pad_t + H / 2}" transform="rotate(-90 12 {pad_t + H / 2})" '
               f'text-anchor="middle">{html.escape(ylabel)}</text>')
    if threshold is not None:
        out.append(f'<line x1="{pad_l}" x2="{pad_l + W}" y1="{py(threshold):.1f}" y2="{py(threshold):.1f}" '
                   f'stroke="#d62728" stroke-dasharray="5,4"/>')
        out.append(f'<text x="{pad_l + W - 2}" y="{py(threshold) - 3:.1f}" text-anchor="end" fill="#d62728">'
                   f'limit {threshold:g}</text>')
    for i, (label, ys) in enumerate(series.items()):
        color = _COLORS[i % len(_COLORS)]
        xs = x if x is not None else [j / fps for j in range(len(ys))]
        segments, cur = [], []
        for xv, yv in zip(xs, ys):
            if _finite(yv):
                cur.append(f"{px(xv):.1f},{py(min(max(yv, lo), hi)):.1f}")
            elif cur:
                segments.append(cur)
                cur = []
        if cur:
            segments.append(cur)
        for seg in segments:
            if len(seg) == 1:
                cx, cy = seg[0].split(",")
                out.append(f'<circle cx="{cx}" cy="{cy}" r="2.5" fill="{color}"/>')
            else:
                out.append(f'<polyline fill="none" stroke="{color}" stroke-width="1.6" points="{" ".join(seg)}"/>')
        out.append(f'<text x="{pad_l + 6 + 130 * (i % 4)}" y="{pad_t + 12 + 12 * (i // 4)}" fill="{color}">'
                   f'{html.escape(label)}</text>')
    out.append("</svg>")
    return "".join(out)


def _fmt(v) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return html.escape(str(v))


RESULT = {"pass": "PASS", "fail": "FAIL", "not_evaluated": "NOT EVALUATED"}


def not_evaluated_checks(report: dict) -> list[str]:
    """Names of the checks of ``report`` that were not evaluated."""
    return [n for n, c in report["checks"].items() if c["status"] == "not_evaluated"]


def verdict(report: dict) -> str:
    """``PASS``, ``FAIL: a, b`` or ``FAIL: no check could be evaluated``."""
    if report["passed"]:
        return "PASS"
    return "FAIL: " + (", ".join(report["failed"]) or "no check could be evaluated")


def verdict_line(report: dict) -> str:
    """The verdict, then ``; not evaluated: c, d`` when some checks were not evaluated."""
    skipped = not_evaluated_checks(report)
    return verdict(report) + ("; not evaluated: " + ", ".join(skipped) if skipped else "")


def summary_table(report: dict) -> str:
    """The plain-text table of every check and the verdict line (what ``anchorhoi-sim check`` prints)."""
    lines = [f"{'check':<26} {'result':<13} {'value':>12}  limit"]
    for name, c in report["checks"].items():
        status = c["status"]
        v = "n/a" if c["value"] is None else f"{c['value']:.4g}"
        line = f"{name:<26} {RESULT[status]:<13} {v:>12}  {c['comparison']} {c['threshold']:g} {c['unit']}"
        if status == "not_evaluated":
            line += f"  ({c.get('reason') or 'nothing to measure'})"
        lines.append(line)
    lines.append(verdict_line(report))
    return "\n".join(lines)


def render_html(report: dict, video: str | None = None) -> str:
    """The self-contained HTML page of a report dict (``video``: relative link to the replay)."""
    fps = float(report["fps"])
    pf = report["per_frame"]
    th = report["thresholds"]
    ok = report["passed"]
    rows = []
    for name, c in report["checks"].items():
        status = c["status"]
        detail = ", ".join(f"{k}={_fmt(v)}" for k, v in c["detail"].items() if not isinstance(v, dict))
        if status == "not_evaluated":
            detail = f'<span class="reason">{html.escape(c.get("reason") or "nothing to measure")}</span>' + \
                     (f"; {detail}" if detail else "")
        rows.append(f'<tr class="{status.replace("_", "-")}"><td>{html.escape(name)}</td>'
                    f'<td>{RESULT[status]}</td><td>{_fmt(c["value"])}</td>'
                    f'<td>{html.escape(c["comparison"])} {_fmt(c["threshold"])}</td><td>{html.escape(c["unit"])}</td>'
                    f'<td>{_fmt(c["frame"])}</td><td>{detail}</td></tr>')
    plots = [
        svg_plot({"human-object depth": pf["human_object_penetration_mm"],
                  "self": pf["self_penetration_mm"], "human-floor": pf["human_floor_penetration_mm"],
                  "object-floor": pf["object_floor_penetration_mm"]},
                 "Penetration per frame", "mm", fps, th["max_human_object_penetration_mm"]),
        svg_plot({g.split("/", 1)[1]: v for g, v in pf.items() if g.startswith("contact_distance_mm/")} or
                 {"closest human-object": pf["human_object_min_distance_mm"]},
                 "Contact: closest skin-object distance per contact group", "mm", fps, th["contact_distance_mm"]),
        svg_plot({"object drift": pf.get("object_drift_cm", [])}, "Object drift: forward simulation vs track", "cm",
                 fps, th["max_object_drift_cm"]),
        svg_plot({"human root": pf["root_residual_force_frac"], "object": pf["object_residual_force_frac"]},
                 "Residual force after contacts", "fraction of weight", fps, th["max_root_residual_force_frac"]),
        svg_plot({"human (max over bodies)": pf.get("human_max_acceleration_m_s2", []),
                  "object": pf.get("object_acceleration_m_s2", [])},
                 "Jitter: acceleration", "m/s^2", fps, th["max_object_acceleration_m_s2"]),
    ]
    sampled = report["sampled"]
    if sampled["volume_frames"]:
        plots.insert(1, svg_plot({"volume": sampled["penetration_volume_cm3"]}, "Penetration volume (sampled frames)",
                                 "cm^3", fps, th["max_penetration_volume_cm3"],
                                 x=[f / fps for f in sampled["volume_frames"]]))
    if "anchor_distance_mm" in pf:
        plots.append(svg_plot({"anchor pairs (mean)": pf["anchor_distance_mm"]}, "Anchor contact distance", "mm",
                              fps, th["max_anchor_distance_mm"]))
    video_html = (f'<h2>Replay</h2><video src="{html.escape(video)}" controls width="640"></video>'
                  f'<p><a href="{html.escape(video)}">{html.escape(video)}</a></p>') if video else ""
    skipped = not_evaluated_checks(report)
    skipped_html = (f'<p class="skipped">Not evaluated (nothing to measure on this run; neither pass nor fail): '
                    f'{html.escape(", ".join(skipped))}</p>') if skipped else ""
    defs = "".join(f"<dt>{html.escape(k)}</dt><dd>{html.escape(v)}</dd>" for k, v in report["definitions"].items())
    metrics = "".join(f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}</td></tr>" for k, v in report["metrics"].items())
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>anchorhoi-sim physics report</title>
<style>
body {{ font-family: sans-serif; margin: 24px; color: #222; max-width: 1100px; }}
table {{ border-collapse: collapse; margin: 8px 0 16px; }}
td, th {{ border: 1px solid #ccc; padding: 3px 8px; font-size: 13px; vertical-align: top; }}
tr.pass td:nth-child(2) {{ color: #1a7f37; font-weight: bold; }}
tr.fail td:nth-child(2) {{ color: #c62828; font-weight: bold; }}
tr.not-evaluated td {{ color: #666; background: #f3f3f3; }}
tr.not-evaluated td:nth-child(2) {{ font-weight: bold; font-style: italic; }}
.reason {{ font-style: italic; }}
.skipped {{ font-size: 15px; color: #555; }}
.verdict {{ font-size: 20px; font-weight: bold; color: {"#1a7f37" if ok else "#c62828"}; }}
dt {{ font-weight: bold; margin-top: 6px; }} dd {{ margin-left: 16px; font-size: 13px; }}
svg {{ display: block; margin: 10px 0; }}
</style></head><body>
<h1>Physics report</h1>
<p>Run: <code>{html.escape(report["run"])}</code> &mdash; {report["frames"]} frames at {fps:g} fps</p>
<p class="verdict">{html.escape(verdict(report))}</p>
{skipped_html}
<table><tr><th>check</th><th>result</th><th>value</th><th>limit</th><th>unit</th><th>worst frame</th><th>detail</th></tr>
{"".join(rows)}</table>
<h2>Plots</h2>
{"".join(plots)}
{video_html}
<h2>Other metrics</h2><table>{metrics}</table>
<h2>Definitions</h2><dl>{defs}</dl>
<p>{html.escape(report["units"])}</p>
</body></html>
"""


def write_report(run_path: Path, report: dict) -> tuple[Path, Path]:
    """Write ``report.json`` and ``report.html`` into ``run_path`` (each atomically)."""
    run_path = Path(run_path)
    video = REPLAY_VIDEO if (run_path / REPLAY_VIDEO).is_file() else None
    report = dict(report, replay_video=video)
    j, h = run_path / REPORT_JSON, run_path / REPORT_HTML
    text = json.dumps(report, indent=1, allow_nan=False) + "\n"
    page = render_html(report, video)
    write_atomic(j, text)
    write_atomic(h, page)
    return j, h
