"""report.html: one self-contained page (charts and pictures as base64 PNG, a few lines of inline JS)."""

from __future__ import annotations

import base64
import math
from html import escape
from pathlib import Path

from ..atomic import AtomicOutput
from .runs import Run

# (key in Run.to_dict(), heading, format, which value is best: "max", "min" or None)
COLUMNS = (
    ("name", "run", "text", None),
    ("kind", "kind", "text", None),
    ("target_bpv", "target bpv", "{:g}", None),
    ("bpv", "bpv", "{:.3f}", "min"),
    ("bytes", "bytes", "{:,}", "min"),
    ("psnr_mean", "PSNR mean dB", "{:.2f}", "max"),
    ("psnr_worst", "PSNR worst dB", "{:.2f}", "max"),
    ("rms_pct_mean", "RMS mean %", "{:.4f}", "min"),
    ("rms_pct_worst", "RMS worst %", "{:.4f}", "min"),
    ("hausdorff_pct_mean", "Hausdorff mean %", "{:.4f}", "min"),
    ("hausdorff_pct_worst", "Hausdorff worst %", "{:.4f}", "min"),
    ("kg", "KG error %", "{:.4f}", "min"),
    ("encode_fps", "encode frames/s", "{:,.1f}", "max"),
    ("decode_fps", "decode frames/s", "{:,.1f}", "max"),
    ("frame_types", "frame types", "text", None),
    ("params", "settings", "text", None),
)
SORT_JS = """
document.querySelectorAll("table.sortable th").forEach((th, col) => th.addEventListener("click", () => {
  const body = th.closest("table").tBodies[0], up = th.dataset.dir !== "asc";
  th.closest("tr").querySelectorAll("th").forEach(h => delete h.dataset.dir);
  th.dataset.dir = up ? "asc" : "desc";
  const key = r => r.cells[col].dataset.v ?? "", num = v => v !== "" && !isNaN(v);
  [...body.rows].sort((a, b) => {
    const x = key(a), y = key(b);
    if (x === "" || y === "") return (x === "") - (y === "");
    const c = num(x) && num(y) ? x - y : x.localeCompare(y);
    return up ? c : -c;
  }).forEach(r => body.appendChild(r));
}));
"""
CSS = """
body{font:15px/1.5 system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;color:#1f2328;background:#f6f8fa;margin:0}
main{max-width:1200px;margin:0 auto;padding:24px 28px 60px}
h1{font-size:26px;margin:0 0 4px}h1 small{color:#57606a;font-weight:400}
h2{font-size:19px;margin:34px 0 10px;border-bottom:1px solid #d0d7de;padding-bottom:4px}
.sub{color:#57606a;margin:0}
.card{background:#fff;border:1px solid #d0d7de;border-radius:8px;padding:14px 18px;margin:12px 0}
ul.claims{list-style:none;padding:0;margin:0}
ul.claims li{padding:8px 12px 8px 14px;margin:6px 0;border-left:4px solid #8c959f;background:#fff;border-radius:4px}
ul.claims li.holds{border-color:#1a7f37}ul.claims li.fails{border-color:#cf222e}
.verdict{font-size:12px;text-transform:uppercase;letter-spacing:.04em;color:#57606a;margin-left:6px}
.failures{border-color:#cf222e;background:#fff5f5}.failures li{margin:4px 0}
figure{margin:14px 0;background:#fff;border:1px solid #d0d7de;border-radius:8px;padding:10px}
figure img{max-width:100%;height:auto;display:block;margin:0 auto}
figcaption{color:#57606a;font-size:13px;margin-top:6px}
.scroll{overflow-x:auto;background:#fff;border:1px solid #d0d7de;border-radius:8px}
table{border-collapse:collapse;font-size:12.5px;white-space:nowrap;width:100%}
th,td{padding:5px 7px;border-bottom:1px solid #eaeef2;text-align:right}
th{position:sticky;top:0;background:#eaeef2;cursor:pointer;user-select:none}
th[data-dir=asc]::after{content:" \\25B2"}th[data-dir=desc]::after{content:" \\25BC"}
td.text,th.text{text-align:left}td.best{background:#dafbe1;font-weight:600}
tr.baseline td:first-child{font-style:italic}tr.failed td{color:#cf222e}
tbody tr:hover{background:#f6f8fa}
code,pre{font:12px ui-monospace,SFMono-Regular,Menlo,monospace;background:#eaeef2;border-radius:4px;padding:1px 4px}
pre{padding:10px;white-space:pre-wrap;word-break:break-all}
dl{display:grid;grid-template-columns:max-content 1fr;gap:2px 14px;margin:0}dt{color:#57606a}
"""


def cell_value(d: dict, key: str, fmt: str) -> tuple[str, str]:
    """(text shown, data-v sort key) of one table cell."""
    v = d.get(key)
    if key == "params":
        v = ", ".join(f"{k}={x:.4g}" if isinstance(x, float) else f"{k}={x}" for k, x in (v or {}).items())
    if key == "frame_types" and v:
        return (v if len(v) <= 16 else v[:16] + "\u2026"), v
    if v is None or v == "":
        return "\u2013", ""
    if isinstance(v, float) and math.isinf(v):
        return "exact \u221e", "1e308"
    if fmt == "text":
        return str(v), str(v)
    return fmt.format(v), repr(v)


def best_values(rows: list[dict]) -> dict[str, float]:
    """Per numeric column the best finite value among the successful lossy runs."""
    out = {}
    for key, _, _, best in COLUMNS:
        values = [r[key] for r in rows if r["status"] == "ok" and not r["lossless"]
                  and isinstance(r.get(key), (int, float)) and math.isfinite(r[key])]
        if best and values:
            out[key] = max(values) if best == "max" else min(values)
    return out


def table(runs: list[Run]) -> str:
    rows = [r.to_dict() for r in runs]
    best = best_values(rows)
    head = "".join(f'<th class="{"text" if fmt == "text" else ""}">{escape(title)}</th>'
                   for _, title, fmt, _ in COLUMNS)
    body = []
    for d in rows:
        cells = []
        for key, _, fmt, _ in COLUMNS:
            text, sort = cell_value(d, key, fmt)
            cls = ["text"] if fmt == "text" else []
            if key in best and d["status"] == "ok" and not d["lossless"] and d.get(key) == best[key]:
                cls.append("best")
            if key == "name" and d["status"] != "ok":
                text += " \u2014 failed"
            title = f' title="{escape(d["error"])}"' if key == "name" and d["error"] else ""
            cells.append(f'<td class="{" ".join(cls)}" data-v="{escape(sort)}"{title}>{escape(text)}</td>')
        body.append(f'<tr class="{d["kind"]} {"" if d["status"] == "ok" else "failed"}">{"".join(cells)}</tr>')
    return (f'<div class="scroll"><table class="sortable" id="runs"><thead><tr>{head}</tr></thead>'
            f'<tbody>{"".join(body)}</tbody></table></div>')


def figure(png: bytes | None, alt: str, caption: str, failure: str | None = None) -> str:
    if png is None:
        why = f"could not be made: {failure}" if failure else "has no data to show"
        return f'<div class="card"><b>{escape(alt)}</b> {escape(why)}.</div>'
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure><img alt="{escape(alt)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{escape(caption)}</figcaption></figure>")


def claims_html(claims: list[dict]) -> str:
    items = []
    for c in claims:
        cls, verdict = {True: ("holds", "holds"), False: ("fails", "does not hold"), None: ("", "")}[c["holds"]]
        tag = f'<span class="verdict">{verdict}</span>' if verdict else ""
        items.append(f'<li class="{cls}"><b>{escape(c["title"])}</b>{tag}<br>{escape(c["text"])}</li>')
    return f'<ul class="claims">{"".join(items)}</ul>'


def failures_html(runs: list[Run], picture_failures: dict) -> str:
    items = [f"<li><b>{escape(r.name)}</b>: {escape(r.error or '')}</li>" for r in runs if not r.ok]
    items += [f"<li>picture <b>{escape(k)}</b>: {escape(v)}</li>" for k, v in picture_failures.items()]
    if not items:
        return ""
    return (f'<div class="card failures"><b>{len(items)} failed</b> (the other runs completed):'
            f'<ul>{"".join(items)}</ul></div>')


def header(doc: dict) -> str:
    i, c, s = doc["input"], doc["chart"], doc["settings"]
    frames = f" (frames {i['frame_range']})" if i["frame_range"] else ""
    return (f'<h1>Geometry video comparison <small>{escape(Path(i["source"]).name)}</small></h1>'
            f'<p class="sub">{i["vertices"]:,} vertices, {i["faces"]:,} faces, {i["frames"]} frames at {i["fps"]:g} '
            f"fps{escape(frames)} &middot; images {s['size']}&times;{s['size']} &middot; chart once in "
            f"{c['seconds']:.2f} s &middot; error on frames {escape(str(s['eval_frames']))} &middot; "
            f"{escape(doc['created'])}</p>")


def about(doc: dict) -> str:
    m = doc["machine"]
    versions = ", ".join(f"{k} {v}" for k, v in doc["versions"].items() if v)
    notes = "".join(f"<dt>{escape(k)}</dt><dd>{escape(v)}</dd>" for k, v in doc["notes"].items() if k != "null")
    notes += "<dt>\u2013</dt><dd>does not apply (or the run failed); exact \u221e: no error at all</dd>"
    info = doc["chart"]["info"]
    return (f'<div class="card"><dl>{notes}'
            f"<dt>chart</dt><dd>cut {escape(str(info.get('cut')))} ({info.get('cut_steps')} growth steps, "
            f"{info.get('segments')} boundary segments) in {doc['chart']['cut_s'] or 0:.2f} s; param "
            f"{escape(str(info.get('param')))} (mean L2 stretch {info.get('mean_l2_stretch', 0):.3f}) in "
            f"{doc['chart']['param_s'] or 0:.2f} s</dd>"
            f"<dt>machine</dt><dd>{escape(str(m['cpu']))}, {m['cpus']} CPUs, {escape(m['system'])}, "
            f"Python {escape(m['python'])}</dd><dt>versions</dt><dd>{escape(versions)}</dd>"
            f"<dt>command</dt><dd><code>{escape(doc['command'] or '(called from Python)')}</code></dd></dl></div>")


def html(doc: dict, runs: list[Run], pngs: dict) -> str:
    """The whole page."""
    p = doc["pictures"]
    failed = p["failed"]
    rate = p["rate"]
    renders = ", ".join(p["renders"])
    parts = [
        header(doc),
        "<h2>Findings</h2>", claims_html(doc["claims"]), failures_html(runs, failed),
        "<h2>Rate and distortion</h2>",
        figure(pngs["rd"], "Rate-distortion chart", "Mean PSNR of the evaluated frames against bits per vertex "
               "(all file bytes); lines: lossy codecs (solid) and baselines (dashed); stars: lossless tracks.",
               failed.get("rd")),
        figure(pngs["frames"], "PSNR per frame", f"PSNR of every evaluated frame, each lossy codec and baseline at "
               f"its run nearest {rate:g} bpv where that is within a factor 2 (like the paper's Figures 6 and 7); "
               "the uncoded 16-bit geometry video "
               "shows the remeshing error that every lossless track keeps.", failed.get("frames")),
        figure(pngs["speed"], "Coding speed", f"Frames per second, each codec at its run nearest {rate:g} bpv: "
               "encode = the final coding pass with the container (the rate search's passes not counted), "
               "decode = unpacking every frame.", failed.get("speed")),
        "<h2>All runs</h2><p>Click a column heading to sort. The best value of each column among the lossy "
        "runs is marked green; hover over a failed run for its error.</p>", table(runs),
        "<h2>Pictures</h2>",
        figure(pngs["renders"], "Reconstructions", f"Original and reconstructions ({renders}); colour: distance of "
               "each reconstructed vertex to the original surface, one scale for every picture (paper Figure 8b).",
               failed.get("renders")),
        figure(pngs["residual"], "Geometry image and residual", f"{p['residual'] or ''}: a frame's geometry image "
               "(X, Y, Z of the bounding box as R, G, B), how far it is from its reference frame, and what is left "
               "to code after the affine prediction.", failed.get("residual")),
        "<h2>How this was measured</h2>", about(doc),
    ]
    return (f'<!DOCTYPE html>\n<html lang="en"><head><meta charset="utf-8">'
            f'<meta name="viewport" content="width=device-width, initial-scale=1">'
            f"<title>gvb compare: {escape(Path(doc['input']['source']).name)}</title><style>{CSS}</style></head>"
            f"<body><main>{''.join(parts)}</main><script>{SORT_JS}</script></body></html>\n")


def write_report(path: Path, page: str) -> None:
    with AtomicOutput(path, suffix=".html") as tmp:
        Path(tmp).write_text(page, encoding="utf-8")
