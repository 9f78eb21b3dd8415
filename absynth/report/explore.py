"""An interactive view of a sweep, beside its static page: ``report/explore.html``.

One row per setting of the swept axes (mean over targets and seeds; a protocol
sweep's one block, as the maps), drawn with Vega-Altair as a self-contained HTML
file (the Vega libraries inlined: no server, no network): parallel coordinates
over the swept axes and the outcomes, each axis scaled to its range, and the
trade-off of hand-path deviation against dissipated power. Brushing a region of
the trade-off highlights its settings on the parallel coordinates and lists them;
clicking a coupling in the legend keeps its settings only.
"""

import numpy as np

from absynth.report import style

OUTCOMES = (  # (column: plain, as Vega-Lite reads a field name; the metric; its scale)
    ("hand_deviation_mm", "hand_path_dev_rms", 1e3),
    ("dissipated_power_W", "mean_power", -1.0),
    ("residual_of_its_C", "constraint_residual", 1.0),
    ("shift_toward_C", "shift_toward_C", 1.0),
    ("wrist_cuff_force_N", "cuff_force_wrist", 1.0),
    ("movement_time_s", "movement_time", 1.0),
)


def settings_table(ds):
    """``(rows, axes, group)``: one dict per setting (the numeric axes' values, the other
    axes' labels, each outcome's mean), the axis columns, and the column that groups
    settings (the coupling, a zip group's setting) or None."""
    numeric, facets = style.grid_dims(ds)
    dims = numeric + facets
    if not dims:
        return [], [], None
    means = {
        name: ds[metric].mean([d for d in ds[metric].dims if d not in dims], skipna=True)
        for name, metric, _ in OUTCOMES
        if metric in ds
    }
    rows = []
    for index in np.ndindex(*[ds.sizes[d] for d in dims]):
        at = dict(zip(dims, index, strict=True))
        row = {d: float(ds[d].values[i]) for d, i in at.items() if d in numeric}
        row |= {d: style.dim_label(ds, d, i) for d, i in at.items() if d in facets}
        for name, _, scale in OUTCOMES:
            if name in means:
                value = float(means[name].isel(at)) * scale
                row[name] = value if np.isfinite(value) else None
        row["setting"] = ", ".join(
            f"{d} {row[d]:g}" if d in numeric else str(row[d]) for d in dims
        )
        rows.append(row)
    return rows, dims, (facets[0] if facets else None)


def chart(ds, title=""):
    """The linked view as an Altair chart, or None for a sweep with no axes."""
    import altair as alt
    import pandas as pd

    rows, dims, group = settings_table(ds)
    if not rows:
        return None
    frame = pd.DataFrame(rows).reset_index(names="row")
    columns = [d for d in dims if d != group] + [n for n, m, _ in OUTCOMES if n in frame]
    brush = alt.selection_interval(name="brush", encodings=["x", "y"])
    pick = alt.selection_point(name="pick", fields=[group], bind="legend") if group else None
    colour = (
        alt.condition(brush, alt.Color(f"{group}:N", title=group), alt.value("lightgray"))
        if group
        else alt.condition(brush, alt.value("steelblue"), alt.value("lightgray"))
    )
    scatter = (
        alt.Chart(frame, title="trade-off: brush a region")
        .mark_point(filled=True, size=60)
        .encode(
            x=alt.X("dissipated_power_W:Q", title="dissipated power [W]"),
            y=alt.Y("hand_deviation_mm:Q", title="hand-path deviation RMS [mm]"),
            color=colour,
            tooltip=["setting"] + columns,
        )
        .add_params(brush)
        .properties(width=340, height=300)
    )
    folded = (
        alt.Chart(frame, title="parallel coordinates: each line a setting, each axis its range")
        .transform_fold(columns, as_=["axis", "value"])
        .transform_joinaggregate(low="min(value)", high="max(value)", groupby=["axis"])
        .transform_calculate(
            scaled="datum.high > datum.low ? (datum.value - datum.low)"
            " / (datum.high - datum.low) : 0.5"
        )
        .mark_line(opacity=0.7)
        .encode(
            x=alt.X("axis:N", sort=columns, title=None, axis=alt.Axis(labelAngle=-30)),
            y=alt.Y("scaled:Q", title="within the axis's range (0 = its min, 1 = its max)"),
            detail="row:N",
            color=colour,
            strokeWidth=alt.condition(brush, alt.value(2.0), alt.value(0.6)),
            tooltip=["setting", "axis:N", "value:Q"],
        )
        .properties(width=max(420, 70 * len(columns)), height=300)
    )
    listed = (
        alt.Chart(frame, title="the brushed settings")
        .transform_filter(brush)
        .transform_window(rank="row_number()")
        .transform_filter("datum.rank <= 20")
        .mark_text(align="left")
        .encode(y=alt.Y("rank:O", axis=None), text="setting:N")
        .properties(width=340, height=300)
    )
    if pick is not None:
        scatter = scatter.add_params(pick).transform_filter(pick)
        folded = folded.transform_filter(pick)
    view = alt.vconcat(folded, alt.hconcat(scatter, listed)).properties(title=title)
    return view.configure_view(strokeWidth=0)


def write(ds, path, title="") -> bool:
    """``path``: the view as one self-contained HTML file; False where nothing to draw."""
    view = chart(ds, title)
    if view is None:
        return False
    view.save(str(path), format="html", inline=True)
    return True
