"""A tuning run's figures from tune_log.csv: the loss and its terms per step, and the
gains' path over a sweep's loss."""

import matplotlib.pyplot as plt
import numpy as np

from absynth.report import style


def tune_curves(log):
    """Loss and each term per iteration."""
    fig, ax = plt.subplots(figsize=(5.6, 3.4), constrained_layout=True)
    steps = np.array([float(r["step"]) for r in log])
    for key in ("loss", "hand_path", "energy", "constraint", "coordination"):
        values = np.array([float(r[key]) for r in log])
        if np.any(values > 0):
            ax.semilogy(steps, np.maximum(values, 1e-12), label=key, lw=2 if key == "loss" else 1)
    rejected = [float(r["step"]) for r in log if r.get("accepted") == "0"]
    for s in rejected:
        ax.axvline(s, color="crimson", lw=0.6)
    ax.set_xlabel("tuning step")
    ax.set_ylabel("loss term (weighted) [-]")
    ax.set_title("tuning: the loss and its terms" + (" (red: rejected steps)" if rejected else ""))
    ax.legend()
    return fig


def tune_trajectory(log, landscape, x="controller.k", y="controller.eps"):
    """The gains' path over a loss landscape computed from a matching sweep."""
    fig, ax = plt.subplots(figsize=(5.0, 3.8), constrained_layout=True)
    if landscape is not None:
        xs, ys, z = landscape
        img = ax.pcolormesh(style.edges(xs), style.edges(ys), z.T, shading="flat", cmap="viridis")
        fig.colorbar(img, ax=ax, label="loss from the sweep's metrics [-]")
    px = [float(r[x]) for r in log]
    py = [float(r[y]) for r in log]
    ax.plot(px, py, "w.-" if landscape is not None else "k.-", lw=1)
    ax.plot(px[0], py[0], "o", color="tab:orange", label="start")
    ax.plot(px[-1], py[-1], "*", color="crimson", ms=12, label="tuned")
    ax.set_xlabel(style.axis_label(x.split(".")[1]))
    ax.set_ylabel(style.axis_label(y.split(".")[1]))
    ax.set_title("the gains' path" + (" over the sweep's loss" if landscape is not None else ""))
    ax.legend()
    return fig
