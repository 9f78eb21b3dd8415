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
    "no power: the control passes too": "differs",
    "not testable": "na",
}


def claims_html(text: str) -> str:
    """claims.md as HTML (Python-Markdown, tables), verdicts coloured by what they say."""
    import markdown

    body = markdown.markdown(text, extensions=["tables"])
    for level in (3, 2, 1):  # under the page's own h1: one level down
        body = body.replace(f"<h{level}>", f"<h{level + 1}>").replace(
            f"</h{level}>", f"</h{level + 1}>"
        )
    body = body.replace("<table>", "<div class='scroll'><table>").replace(
        "</table>", "</table></div>"
    )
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


TIMING_WORDS = {
    "run_s": "simulating",
    "wall_s": "end to end",
    "rollouts_per_s": "rollouts per second",
}


def timing_label(name: str) -> str:
    """A timing's key as a reader says it: compile_s.outcome -> compiling the outcome program."""
    if name.startswith("compile_s."):
        return f"compiling the {name.split('.', 1)[1]} program"
    if name == "compile_s":
        return "compiling"
    return TIMING_WORDS.get(name, name.replace("_", " "))


CSS = (
    "body{font-family:sans-serif;max-width:1100px;margin:1em auto;padding:0 .8em;color:#222;"
    "line-height:1.4}h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em}"
    "h3{font-size:1.05em}figure{margin:1.5em 0}img{max-width:100%;height:auto;"
    "border:1px solid #ddd}.scroll{overflow-x:auto;max-width:100%}"
    "table{border-collapse:collapse;margin:.5em 0}td,th{padding:2px 8px;"
    "border-bottom:1px solid #ddd;text-align:right;vertical-align:top}"
    "th:first-child,td:first-child{text-align:left}td.num{white-space:nowrap}"
    "figcaption{font-size:90%;color:#444}pre{background:#f6f6f6;padding:1em;overflow-x:auto}"
    ".claims td,.claims th{text-align:left;font-size:90%;overflow-wrap:normal;"
    "word-break:normal;min-width:4em}.claims td:first-child{min-width:12em}"
    "strong[class^=verdict]{white-space:nowrap}"
    ".verdict-ok{color:#1a7f37}.verdict-differs{color:#b35900}.verdict-na{color:#777}"
    ".headline{font-size:1.1em;background:#f3f6fa;padding:.6em .8em;border-left:4px solid"
    " #2f6db3}nav.toc{font-size:90%;display:flex;flex-wrap:wrap;gap:.2em .9em}"
    "nav.toc a{white-space:nowrap}"
    "@media (max-width:600px){body{font-size:15px}td,th{padding:2px 4px}}"
)
FILES = (
    ("manifest.json", "what ran: versions, commit, devices, seed, timings, status"),
    ("config.toml", "the effective config"),
    ("plan.json", "the sweep's expansion"),
    ("claims.md", "the claims and their verdicts"),
    ("identification.json", "the coupling's identification and its limits"),
    ("metrics.nc", "every metric (xarray, netCDF)"),
    ("traces.nc", "100 Hz traces"),
    ("learning.nc", "per trial, what was learnt"),
    ("tune_log.csv", "the tuning's steps"),
    ("tuned.toml", "the tuned gains"),
    ("holdout.json", "start against tuned on held-out cases"),
    ("sensitivity.nc", "local sensitivities"),
    ("sobol.nc", "Sobol' indices"),
    ("morris.nc", "Morris indices"),
)


def _table(rows, head=None) -> str:
    """A table in a horizontally scrolling box (narrow screens never overflow the page)."""
    h = "".join(f"<th>{html.escape(str(c))}</th>" for c in head) if head else ""
    body = "".join(
        "<tr>"
        + "".join(
            (f"<th>{html.escape(str(c))}</th>" if i == 0 and not head else
             f"<td class='{'num' if i else ''}'>{html.escape(str(c))}</td>")
            for i, c in enumerate(row)
        )
        + "</tr>"
        for row in rows
    )  # fmt: skip
    return f"<div class='scroll'><table>{'<tr>' + h + '</tr>' if h else ''}{body}</table></div>"


def _anchor(text: str) -> str:
    return "".join(c if c.isalnum() else "-" for c in text.lower()).strip("-")


def headline(manifest, table) -> str:
    """What a reader wants first: an experiment's verdict count, a sweep's size and axes."""
    if manifest.get("summary"):
        return str(manifest["summary"])
    dims = table.get("_dims")
    if not dims:
        return f"{manifest.get('kind', 'run')} {manifest.get('status', '')}".strip()
    axes = " x ".join(f"{d} ({n})" for d, n in dims.items() if d != "trial")
    counts = ", ".join(
        f"{table[k]} {k[1:]}" for k in ("_diverged", "_unstable", "_unfinished") if k in table
    )
    trials = manifest.get("trials_per_point", 1)
    if trials > 1:  # a protocol sweep: its lanes, their trials, the recorded ones
        size = (
            f"{manifest.get('rollouts')} protocols of {trials} trials (and "
            f"{manifest.get('references')} transparent references), {dims.get('trial')} "
            f"recorded trials each, over {axes}"
        )
    else:
        size = f"{table.get('_rollouts')} rollouts over {axes}"
    best = "".join(f"; {b}" for b in table.get("_best", []))
    return f"{size}: {counts}{best}."


def _unfinished_banner(manifest) -> list:
    """A run whose manifest does not say complete is drawn as what it is."""
    status = manifest.get("status")
    if status in (None, "complete"):
        return []
    why = f": {manifest['error']}" if manifest.get("error") else ""
    return [
        f"<p class='headline'><strong>This run is {html.escape(str(status))}{html.escape(why)}"
        "; the figures below are of what it wrote before it stopped.</strong></p>"
    ]


def page_html(rep, manifest, table, extra) -> str:
    title = f"absynth {manifest.get('kind', 'run')}: {manifest.get('name', rep.run_dir.name)}"
    sections = list(dict.fromkeys(sec for sec, *_ in rep.items))
    toc = [("summary", "Summary")] + ([("claims", "Claims")] if extra else [])
    toc += [(_anchor(s), s) for s in sections] + [("provenance", "Provenance and files")]
    h = [
        "<!doctype html><html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        f"<title>{html.escape(title)}</title><style>{CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        *_unfinished_banner(manifest),
        f"<p class='headline'><strong>{html.escape(headline(manifest, table))}</strong></p>",
        "<nav class='toc'>" + "".join(f"<a href='#{a}'>{html.escape(n)}</a>" for a, n in toc)
        + "</nav>",
    ]  # fmt: skip
    if rep.explore:
        h.append(
            f"<p><a href='{rep.explore}'><strong>Explore the sweep</strong></a>: parallel "
            "coordinates over its axes and outcomes, linked to its trade-off (brush a region "
            "to see which settings it holds); one file, no server, works offline.</p>"
        )
    h.append("<h2 id='summary'>Summary</h2>")
    groups = table.get("_groups")
    rows = [(k, v) for k, v in table.items() if not k.startswith("_")]
    if groups:
        h.append(
            f"<p>Means of each {html.escape(table['_group_by'])} on its own (never pooled), "
            "over every rollout that did not diverge.</p>"
        )
        head = ["metric", "unit"] + list(groups)
        h.append(
            _table(
                [
                    [k, METRICS[k].unit] + [f"{groups[g][k]:.4g}" for g in groups]
                    for k, _ in rows
                ],
                head,
            )
        )
    elif rows:
        h.append("<p>Over every rollout that did not diverge.</p>")
        h.append(
            _table(
                [
                    [k, METRICS[k].unit] + [f"{x:.4g}" for x in v]
                    for k, v in rows
                ],
                ["metric", "unit", "mean", "sd", "min", "max"],
            )
        )
    if extra:
        h.append("<section class='claims' id='claims'>" + claims_html(extra) + "</section>")
    for note in rep.notes:
        h.append(f"<p><em>{html.escape(note)}</em></p>")
    section = None
    for number, (sec, png, caption, svg) in enumerate(rep.items, start=1):
        if sec != section:
            h.append(f"<h2 id='{_anchor(sec)}'>{html.escape(sec)}</h2>")
            section = sec
            if sec == "filmstrip" and rep.video:  # the video first, the filmstrip its still
                video, still, words = rep.video
                h.append(
                    f"<figure><video controls muted playsinline preload='metadata' "
                    f"poster='{still}' src='{video}' style='max-width:100%'>"
                    f"<img src='{still}' alt='the reach, key frames'></video>"
                    f"<figcaption>{html.escape(words)} <a href='{video}'>[mp4]</a>"
                    "</figcaption></figure>"
                )
        link = f" <a href='{svg}'>[svg]</a>" if svg else ""
        h.append(
            f"<figure><a href='{png}'><img src='{png}' alt='{html.escape(caption[:120])}' "
            f"loading='lazy'></a><figcaption><strong>Figure {number}.</strong> "
            f"{html.escape(caption)}{link}</figcaption></figure>"
        )
    h.append("<h2 id='provenance'>Provenance and files</h2>")
    h.append(_table(provenance(manifest, table)))
    timings = flat_timings(manifest.get("timings") or {})
    if timings:
        h.append("<h3>Timings</h3>")
        h.append(
            _table(
                [
                    [timing_label(k), f"{v:.4g} {'/s' if k.endswith('per_s') else 's'}"]
                    for k, v in timings
                ]
            )
        )
    h.append("<h3>Files of this run</h3><ul>")
    for name, what in FILES:
        if (rep.run_dir / name).is_file():
            h.append(f"<li><a href='../{name}'>{name}</a>: {html.escape(what)}</li>")
    h.append("</ul></body></html>")
    return "\n".join(h)


def provenance(manifest, table) -> list:
    """The rows of the provenance table: what ran, when, from what, on what."""
    git = manifest.get("git") or {}
    commit = git.get("commit")
    if commit and git.get("dirty"):
        commit += " (with uncommitted changes)"
    versions = manifest.get("versions") or {}
    rows = [
        ("command", manifest.get("command")),
        ("started", manifest.get("created")),
        ("status", manifest.get("status")),
        ("rollouts", table.get("_rollouts", manifest.get("rollouts"))),
        ("diverged", table.get("_diverged", manifest.get("diverged"))),
        ("seed", manifest.get("seed")),
        ("config hash", manifest.get("config_hash")),
        ("git commit", commit),
        ("devices", ", ".join(manifest.get("devices", []))),
        ("versions", ", ".join(f"{k} {v}" for k, v in versions.items())),
    ]
    return [(k, v) for k, v in rows if v not in (None, "")]
