"""``OUTDIR/index.html``: a self-contained page of a batch's results (summary, previews, hole tables, links)."""

from __future__ import annotations

import contextlib
import datetime as _dt
import html
import json
from pathlib import Path
from urllib.parse import quote

from stages.load import atomic_write

from pipeline import __version__

from .manifest import MANIFEST

INDEX = "index.html"
_HOLE_ROWS = 200  # hole-table rows per scan in index.html (the report has them all)


_CSS = """
body{font:14px/1.4 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:24px;color:#1d2330;background:#f6f7f9}
h1{font-size:22px;margin:0 0 4px} h2{font-size:17px;margin:0 0 8px} .muted{color:#667085}
table{border-collapse:collapse;background:#fff;margin:8px 0} th,td{padding:4px 8px;border-bottom:1px solid #e4e7ec;
text-align:right;vertical-align:top} th{background:#eef1f5;font-weight:600} td.l,th.l{text-align:left}
.cards{display:flex;gap:12px;margin:14px 0} .card{background:#fff;border:1px solid #e4e7ec;border-radius:8px;
padding:8px 16px;min-width:90px} .card b{display:block;font-size:22px}
.scan{background:#fff;border:1px solid #e4e7ec;border-radius:8px;padding:14px 16px;margin:16px 0}
.scan img{max-width:min(100%,900px);height:auto;border:1px solid #e4e7ec;border-radius:4px;display:block;margin:6px 0}
.st{display:inline-block;padding:1px 8px;border-radius:10px;font-size:12px;font-weight:600}
.repaired,.filled{background:#dcfae6;color:#067647} .skipped{background:#eaecf0;color:#344054}
.failed{background:#fee4e2;color:#b42318} .fallback{background:#fef0c7;color:#93370d}
.notrun{background:#f2f4f7;color:#667085} .err{color:#b42318;font-family:ui-monospace,monospace}
a{color:#175cd3} code{font-family:ui-monospace,monospace;font-size:12px} details{margin:8px 0}
"""


def _fmt(v):
    if isinstance(v, float):
        return f"{v:.5g}"
    if v is None:
        return ""
    return str(v)


def _ta(h):
    target, achieved = h.get("target") or {}, h.get("achieved") or {}
    parts = []
    for k in sorted(set(target) | set(achieved)):
        parts.append(f"{k} {_fmt(target.get(k)) or '-'} / {_fmt(achieved.get(k)) or '-'}")
    return "; ".join(parts)


def _badge(status):
    cls = "notrun" if status == "not run" else status
    return f'<span class="st {html.escape(cls)}">{html.escape(status)}</span>'


def _href(rel):
    return quote(rel)


def write_index(outdir, jobs, entries, pipe, chash, result, *, source) -> Path:
    """``OUTDIR/index.html``: the summary, then each scan's preview, hole table and outputs. Written atomically."""
    outdir = Path(outdir)
    esc = html.escape
    c = result.counts
    now = _dt.datetime.now().astimezone().isoformat(timespec="seconds")
    out = ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
           '<meta name="viewport" content="width=device-width, initial-scale=1">',
           f"<title>scanmend batch: {len(jobs)} scans</title><style>{_CSS}</style></head><body>",
           f"<h1>scanmend batch</h1><div class='muted'>{esc(now)} &middot; scanmend {esc(__version__)} &middot; "
           f"config <code>{esc(source)}</code> (hash <code>{chash[:12]}</code>) &middot; "
           f"{result.seconds:.1f} s &middot; <a href='{MANIFEST}'>manifest.jsonl</a></div>",
           "<div class='cards'>"]
    for label in ("repaired", "failed", "skipped") + (("not run",) if c.get("not run") else ()):
        out.append(f"<div class='card'><b>{c.get(label, 0)}</b>{esc(label)}</div>")
    out.append("</div>")
    out.append("<table><tr><th class='l'>scan</th><th>holes</th><th>filled</th><th>fallbacks</th>"
               "<th>seconds</th><th class='l'>status</th></tr>")
    reports = {}
    for j in jobs:
        e = entries[j.rel]
        rep_rel = next((o for o in e.get("outputs") or [] if o.endswith(".report.json")), None)
        if rep_rel and (outdir / rep_rel).is_file():
            with contextlib.suppress(OSError, ValueError):
                reports[j.rel] = json.loads((outdir / rep_rel).read_text())
        anchor = "scan-" + quote(j.rel, safe="")
        secs = "" if e["status"] == "not run" else f"{e.get('seconds', 0.0):.2f}"
        out.append(f"<tr><td class='l'><a href='#{esc(anchor)}'>{esc(j.rel)}</a></td><td>{_fmt(e.get('holes'))}</td>"
                   f"<td>{_fmt(e.get('filled'))}</td><td>{_fmt(e.get('fallback'))}</td><td>{secs}</td>"
                   f"<td class='l'>{_badge(e['status'])}</td></tr>")
    out.append("</table>")
    out.append("<details><summary>config</summary><pre><code>"
               f"{esc(json.dumps(pipe.describe(), indent=2))}</code></pre></details>")
    for j in jobs:
        e = entries[j.rel]
        anchor = "scan-" + quote(j.rel, safe="")
        out.append(f"<section class='scan' id='{esc(anchor)}'><h2>{esc(j.rel)} {_badge(e['status'])}</h2>")
        if e.get("error"):
            out.append(f"<div class='err'>{esc(e['error'])}</div>")
        outs = [o for o in e.get("outputs") or [] if (outdir / o).exists()]
        if outs:
            out.append("<div>" + " &middot; ".join(f"<a href='{_href(o)}'>{esc(Path(o).name)}</a>" for o in outs)
                       + "</div>")
        preview = next((o for o in outs if o.endswith(".preview.png")), None)
        if preview:
            out.append(f"<img src='{_href(preview)}' alt='preview of {esc(j.rel)}' loading='lazy'>")
        rep = reports.get(j.rel)
        if rep:
            f = rep.get("frame", {})
            out.append(f"<div class='muted'>{rep.get('points_in')} points in, +{rep.get('points_added')} added, "
                       f"{rep.get('faces')} faces; cell {_fmt(f.get('cell_size'))}, grid "
                       f"{'x'.join(str(g) for g in f.get('grid', []))}</div>")
            for w in rep.get("warnings", []):
                out.append(f"<div class='err'>warning: {esc(str(w))}</div>")
            holes = rep.get("holes", [])
            if holes:
                out.append("<table><tr><th>id</th><th>cells</th><th>area</th><th class='l'>method</th>"
                           "<th class='l'>status</th><th class='l'>reason</th>"
                           "<th class='l'>target / achieved</th></tr>")
                for h in holes[:_HOLE_ROWS]:
                    out.append(f"<tr><td>{_fmt(h.get('id'))}</td><td>{_fmt(h.get('cells'))}</td>"
                               f"<td>{_fmt(h.get('area'))}</td><td class='l'>{esc(_fmt(h.get('method')))}</td>"
                               f"<td class='l'>{_badge(str(h.get('status')))}</td>"
                               f"<td class='l'>{esc(_fmt(h.get('reason')))}</td>"
                               f"<td class='l'>{esc(_ta(h))}</td></tr>")
                out.append("</table>")
                if len(holes) > _HOLE_ROWS:
                    out.append(f"<div class='muted'>{len(holes) - _HOLE_ROWS} more hole(s) in the report</div>")
            else:
                out.append("<div class='muted'>no holes</div>")
        out.append("</section>")
    out.append("</body></html>\n")
    text = "\n".join(out)
    for stale in outdir.glob(f".{INDEX}.*.tmp.html"):  # left by a run killed while writing the page
        with contextlib.suppress(OSError):
            stale.unlink()
    return atomic_write(outdir / INDEX, lambda tmp: Path(tmp).write_text(text, encoding="utf-8"))
