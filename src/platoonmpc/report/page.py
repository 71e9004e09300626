"""The report as one HTML page: the claims table, Figs. 2–5 reproduced, the QP time, the
ablations and the campaign plots, with the figures as files under ``figures/`` referenced
by relative paths and the style inline — the folder works offline, nothing external.
"""

from __future__ import annotations

from html import escape
from typing import Iterable

__all__ = ["render", "fmt", "table_html", "kv_html"]

CSS = """
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;
max-width:1180px;padding:0 24px 60px;color:#1d232a;line-height:1.45}
h1{font-size:1.6em;margin:28px 0 4px}h2{margin-top:40px;border-bottom:1px solid #ccd;
padding-bottom:4px}h3{margin:22px 0 6px}
.sub{color:#556;margin:0 0 16px}
.banner{background:#fff4d6;border:1px solid #e0b84c;padding:10px 14px;border-radius:6px;
margin:12px 0;font-weight:600}
.summary{padding:12px 16px;border-radius:6px;margin:14px 0;font-size:1.1em}
.allpass{background:#e3f4e6;border:1px solid #7cc48a}
.somefail{background:#fbe4e4;border:1px solid #d98080}
table{border-collapse:collapse;margin:8px 0 14px;font-size:.88em;width:100%}
th,td{border:1px solid #d5d9e0;padding:4px 7px;vertical-align:top;text-align:left}
th{background:#f0f2f6}td.num{text-align:right;font-variant-numeric:tabular-nums;
white-space:nowrap}
td.pass{background:#e3f4e6;color:#17612a;font-weight:700;text-align:center}
td.fail{background:#fbe4e4;color:#8b1a1a;font-weight:700;text-align:center}
td.quote{font-style:italic;color:#334}table.claims{table-layout:fixed}
table.claims td{overflow-wrap:anywhere}
td.meas{text-align:right;font-variant-numeric:tabular-nums}ul.toc{columns:2;margin:8px 0}
code{background:#f0f2f6;padding:0 3px;border-radius:3px;font-size:.92em}
.figs{display:flex;flex-wrap:wrap;gap:14px}
figure{margin:6px 0;flex:1 1 520px;max-width:100%}
figure img{max-width:100%;border:1px solid #e3e6ea}
figcaption{font-size:.85em;color:#445}
blockquote{margin:6px 0 10px;padding:4px 12px;border-left:3px solid #99a;color:#334;
font-style:italic}
.note{font-size:.88em;color:#445}details{text-align:left;margin-top:4px}
summary{cursor:pointer;color:#445;font-size:.85em}
"""


def fmt(v) -> str:
    """A figure for a table cell: integers as they are, floats to 3–4 significant digits,
    lists comma-separated, None as a dash."""
    if v is None:
        return "–"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if v != v:
            return "–"
        if v == int(v) and abs(v) < 1e6:
            return str(int(v))
        a = abs(v)
        return f"{v:.1f}" if a >= 100 else f"{v:.3f}" if a >= 0.1 else f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(fmt(x) for x in v)
    return str(v)


def _e(text) -> str:
    return escape(str(text), quote=True)


def _figure(src: str, caption: str) -> str:
    return (f'<figure><a href="{_e(src)}"><img src="{_e(src)}" alt="{_e(caption)}">'
            f'</a><figcaption>{_e(caption)}</figcaption></figure>')


def _figures(items: Iterable[tuple[str, str]]) -> str:
    return '<div class="figs">' + "".join(_figure(s, c) for s, c in items) + "</div>"


def _claims_table(claims: list[dict]) -> str:
    cols = "".join(f"<col style='width:{w}%'>" for w in (15, 6, 23, 29, 12, 9, 6))
    head = (f"<colgroup>{cols}</colgroup><tr><th>claim</th><th>figure</th><th>what we measure</th><th>the paper's "
            "words</th><th>measured</th><th>criterion</th><th>result</th></tr>")
    rows = []
    for c in claims:
        why = c["detail"].get("why")
        measured = fmt(c["measured"]) + (f" {c['unit']}" if c["unit"] not in ("-", "") else "")
        if why:
            measured += f"<br><span class='note'>{_e(why)}</span>"
        more = {k: v for k, v in c["detail"].items() if k != "why"}
        if more:
            measured += ("<details><summary>details</summary><span class='note'>" +
                         "<br>".join(f"{_e(k)}: {_e(fmt(v))}" for k, v in more.items()) +
                         "</span></details>")
        ok = c["passed"]
        rows.append(
            f"<tr id='claim-{_e(c['id'])}'><td><code>{_e(c['id'])}</code><br>"
            f"<span class='note'>run <code>{_e(c['run'])}</code></span></td>"
            f"<td>{_e(c['figure'])}</td><td>{_e(c['claim'])}</td>"
            f"<td class='quote'>“{_e(c['paper'])}”</td><td class='meas'>{measured}</td>"
            f"<td>{_e(c['threshold'])}</td>"
            f"<td class='{'pass' if ok else 'fail'}'>{'pass' if ok else 'FAIL'}</td></tr>")
    return f"<table class='claims'>{head}{''.join(rows)}</table>"


def table_html(t: dict) -> str:
    head = "<tr><th></th>" + "".join(f"<th>{_e(c)}</th>" for c in t["columns"]) + "</tr>"
    rows = "".join(f"<tr><td>{_e(r['label'])}</td>" +
                   "".join(f"<td class='num'>{_e(fmt(v))}</td>" for v in r["values"]) +
                   "</tr>" for r in t["rows"])
    note = f"<p class='note'>{_e(t['note'])}</p>" if t.get("note") else ""
    return f"<h3>{_e(t['title'])}</h3><table>{head}{rows}</table>{note}"


def kv_html(rows: Iterable[tuple[str, object]]) -> str:
    return "<table>" + "".join(f"<tr><th>{_e(k)}</th><td>{_e(fmt(v))}</td></tr>"
                               for k, v in rows) + "</table>"


def render(doc: dict, sections: list[tuple[str, str, list[tuple[str, str]], str]]) -> str:
    """The page of ``claims.json``'s content ``doc`` and the figure sections.

    ``sections``: ``(anchor, heading, [(figure path, caption), ...], html)`` in order:
    each paper figure's section and the ablations, the figure paths relative to the page;
    ``html`` is placed under the figures (tables, notes).
    """
    meta, claims = doc["meta"], doc["claims"]
    passed = sum(c["passed"] for c in claims)
    allok = passed == len(claims)
    parts = [f"<h1>platoonmpc — reproduction report</h1><p class='sub'>"
             f"{_e(meta['paper'])}</p>"]
    if meta["quick"]:
        parts.append("<div class='banner'>QUICK REPORT: shortened runs with "
                     f"{meta['quick_cars']} cars — a check that the report works, not the "
                     "paper's setting. Run <code>platoonmpc report</code> without --quick "
                     "for the reproduction.</div>")
    parts.append(f"<div class='summary {'allpass' if allok else 'somefail'}'><b>{passed} of "
                 f"{len(claims)} claims pass.</b> <code>platoonmpc report</code> exits with "
                 f"0 when all pass, 1 otherwise. Generated {_e(meta['generated_utc'])} in "
                 f"{meta['wall_s']:.0f} s (load average {fmt(meta['load_average_1min']['start'])}"
                 f" → {fmt(meta['load_average_1min']['end'])} on "
                 f"{meta['load_average_1min']['cpus']} CPUs); platoonmpc {_e(meta['versions']['platoonmpc'])}"
                 f", commit <code>{_e(meta['versions'].get('git_commit') or '?')}</code>."
                 "</div>")
    toc = "".join(f"<li><a href='#{_e(a)}'>{_e(h)}</a></li>" for a, h, _, _ in sections)
    parts.append(f"<ul class='toc'><li><a href='#claims'>Claims</a></li>{toc}"
                 "<li><a href='#provenance'>Provenance</a></li></ul>")
    parts.append("<h2 id='claims'>Claims</h2><p class='note'>Each claim of the paper's "
                 "Section IV, measured on our runs of its scenarios (ids ending in "
                 "<code>.gp-on</code>: the same criterion on the run with the GP residual "
                 "model on). The criteria are in <code>platoonmpc.report.claims</code> and "
                 "<code>docs/report.md</code>.</p>" + _claims_table(claims))
    for anchor, heading, figs, html in sections:
        parts.append(f"<h2 id='{_e(anchor)}'>{_e(heading)}</h2>{html}{_figures(figs)}")
    runs = "".join(
        f"<tr><td><code>{_e(k)}</code></td><td>{_e(r['what'])}</td><td>{_e(r['source'])}"
        f"</td><td class='num'>{r['wall_s']:.1f}</td><td><code>{_e(r['config_sha256'][:16])}"
        f"</code></td></tr>" for k, r in meta["runs"].items())
    parts.append("<h2 id='provenance'>Provenance</h2><table><tr><th>run</th><th>what</th>"
                 "<th>source</th><th>wall [s]</th><th>config SHA-256</th></tr>"
                 f"{runs}</table>" + kv_html(meta["versions"].items()) +
                 "<p class='note'>Each run's folder (config.json, timeseries.csv, "
                 "metrics.json) is under <code>runs/</code>; "
                 "<code>platoonmpc run --config runs/KEY/config.json</code> replays it, and "
                 "<code>platoonmpc report --from runs</code> reuses them.</p>")
    body = "\n".join(parts)
    return ("<!DOCTYPE html>\n<html lang='en'><head><meta charset='utf-8'>"
            "<meta name='viewport' content='width=device-width, initial-scale=1'>"
            f"<title>platoonmpc reproduction report</title><style>{CSS}</style></head>"
            f"<body>\n{body}\n</body></html>\n")
