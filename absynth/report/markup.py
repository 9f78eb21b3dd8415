"""The report's HTML: the page around its figures (manifest, timings, tables) and
claims.md rendered with its verdicts coloured."""

import html

from absynth.sim.metrics import METRICS

VERDICT_CLASS = {
    "reproduced": "ok",
    "holds": "ok",
    "calibrated": "na",
    "by construction": "na",
    "differs from the source": "differs",
    "does not hold": "differs",
    "misses its calibration": "differs",
    "violated: a bug": "differs",
    "not testable": "na",
}


def claims_html(text: str) -> str:
    """claims.md as HTML (Python-Markdown, tables), verdicts coloured by what they say."""
    import markdown

    body = markdown.markdown(text, extensions=["tables"])
    for verdict, cls in VERDICT_CLASS.items():
        body = body.replace(
            f"<strong>{verdict}</strong>", f"<strong class='verdict-{cls}'>{verdict}</strong>"
        )
    return body


def flat_timings(timings, prefix=""):
    """``[(name, seconds)]`` of a manifest's (nested) timings."""
    out = []
    for k, v in timings.items():
        if isinstance(v, dict):
            out += flat_timings(v, f"{prefix}{k}.")
        elif isinstance(v, (int, float)):
            out.append((f"{prefix}{k}", float(v)))
    return out


def page_html(rep, manifest, table, extra) -> str:
    title = f"absynth {manifest.get('kind', 'run')}: {manifest.get('name', rep.run_dir.name)}"
    h = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>",
        "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
        "figure{margin:1.5em 0}img{max-width:100%;border:1px solid #ddd}"
        "table{border-collapse:collapse}td,th{padding:2px 8px;border-bottom:1px solid #ddd;"
        "text-align:right}th:first-child,td:first-child{text-align:left}"
        "figcaption{font-size:90%;color:#444}pre{background:#f6f6f6;padding:1em}"
        ".claims table{width:100%;table-layout:fixed}.claims td,.claims th{text-align:left;"
        "vertical-align:top;overflow-wrap:anywhere;font-size:90%}"
        ".verdict-ok{color:#1a7f37}.verdict-differs{color:#b35900}.verdict-na{color:#777}"
        "</style>"
        "</head><body>",
        f"<h1>{html.escape(title)}</h1>",
    ]
    facts = [
        ("status", manifest.get("status")),
        ("rollouts", table.get("_rollouts", manifest.get("rollouts"))),
        ("diverged", table.get("_diverged", manifest.get("diverged"))),
        ("devices", ", ".join(manifest.get("devices", []))),
        ("config hash", manifest.get("config_hash")),
        ("git commit", (manifest.get("git") or {}).get("commit")),
    ]
    h.append(
        "<table>"
        + "".join(
            f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>"
            for k, v in facts
            if v is not None
        )
        + "</table>"
    )
    timings = flat_timings(manifest.get("timings") or {})
    if timings:
        h.append("<h2>Timings</h2><table>")
        h += [
            f"<tr><th>{html.escape(k)}</th><td>{v:.4g} {'/s' if k.endswith('per_s') else 's'}"
            "</td></tr>"
            for k, v in timings
        ]
        h.append("</table>")
    rows = [(k, v) for k, v in table.items() if not k.startswith("_")]
    by_mode = table.get("_by_mode")
    if by_mode:
        modes = list(by_mode)
        h.append(
            "<h2>Summary per mode</h2><p>Means over the pointings of each mode (diverged "
            "ones excluded).</p><table><tr><th>metric</th><th>unit</th>"
            + "".join(f"<th>{html.escape(m)}</th>" for m in modes)
            + "</tr>"
        )
        for k, _ in rows:
            h.append(
                f"<tr><td>{k}</td><td>{html.escape(METRICS[k].unit)}</td>"
                + "".join(f"<td>{by_mode[m][k]:.4g}</td>" for m in modes)
                + "</tr>"
            )
        h.append("</table>")
    elif rows:
        h.append(
            "<h2>Summary</h2><p>Over every rollout that did not diverge.</p><table><tr>"
            "<th>metric</th><th>unit</th><th>mean</th><th>sd</th><th>min</th><th>max</th>"
            "</tr>"
        )
        for k, (mean, sd, lo, hi) in rows:
            h.append(
                f"<tr><td>{k}</td><td>{html.escape(METRICS[k].unit)}</td><td>{mean:.4g}</td>"
                f"<td>{sd:.4g}</td><td>{lo:.4g}</td><td>{hi:.4g}</td></tr>"
            )
        h.append("</table>")
    if extra:
        h.append("<section class='claims'>" + claims_html(extra) + "</section>")
    for note in rep.notes:
        h.append(f"<p><em>{html.escape(note)}</em></p>")
    section = None
    for sec, png, caption, svg in rep.items:
        if sec != section:
            h.append(f"<h2>{html.escape(sec)}</h2>")
            section = sec
        link = f" <a href='{svg}'>[svg]</a>" if svg else ""
        h.append(
            f"<figure><a href='{png}'><img src='{png}' alt='{html.escape(png)}'></a>"
            f"<figcaption>{html.escape(caption)}{link}</figcaption></figure>"
        )
    h.append("</body></html>")
    return "\n".join(h)
