"""Figures computed from results, for any study: the area of E_spec(d) against d, and layout helpers that the
case packages' own figures use."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

def figure_grid(ncols: int = 1, width: float = 6.2, height: float = 5.2):
    """A row of ``ncols`` axes: (figure, list of axes)."""
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, list(axes[0])


def area_curve_figure(result):
    """Certified area of E_spec(d) against d (fraction of X0), with each estimated metric marked: how much of
    the environment set each distance leaves. ``result`` is a ``reachsafe.study.StudyResult``."""
    fig, (ax,) = figure_grid(1, 6.0, 4.2)
    curve = result.area_curve
    ax.plot(curve["d"], curve["area"], color="blue", label=r"$E_{spec}(d)$ (model)")
    if "E_S" in result.areas:
        ax.axhline(result.areas["E_S"], color="red", ls="--", label=r"$E_S$ (system, ground truth)")
    colours = {"d_a": "magenta", "d_a2": "purple", "d_b": "green", "d_b_informative": "darkgreen"}
    for name, value in result.distances.items():
        if np.isfinite(value):
            ax.axvline(value, color=colours.get(name, "k"), ls=":", label=f"{name} = {value:.3f}")
    ax.set(xlabel="distance d", ylabel="area of $E_{spec}(d)$ [fraction of X0]", ylim=(0, 1.05),
           title=f"{result.name}: safe environments against d")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def identification_figure(report: dict, details: dict):
    """What the model gets wrong and what fixes it (``reachsafe.identification.identify_log``): (left) the
    held-out window the base model predicts worst in the spec's output, measured against base and extended
    rollouts; (right) the base model's mean one-step error in the rate of its last state on the fit
    trajectories against candidate features (each state, each control, time), with 95 % intervals."""
    base, extended, train = details["baseline"], details["extended"], details["training_baseline"]
    fig = plt.figure(figsize=(12, 6.4))
    ax = fig.add_subplot(1, 2, 1)
    worst = int(np.argmax(base["window_sup_error"]))
    t = np.arange(base["window_measured"].shape[1]) * details["dt"]
    ax.plot(t, base["window_measured"][worst], color="k", lw=1, label="measured (held out)")
    ax.plot(t, base["window_simulated"][worst], color="red", label="base model")
    ax.plot(t, extended["window_simulated"][worst], color="green", ls="--", label="extended model")
    names = ", ".join(e["name"] for e in report["effects"]) or "none"
    states = details["states"]
    ax.set(xlabel="time in window [s]", ylabel=states[details["output"]],
           title=f"worst held-out window; effects named: {names}")
    ax.legend(fontsize=8)
    residual = train["one_step_residual"][:, -1] / details["dt"]
    u = train["one_step_u"].reshape(len(residual), -1)
    features = ([(name, train["one_step_state"][:, j]) for j, name in enumerate(states)]
                + [(f"control {j}", u[:, j]) for j in range(u.shape[1])] + [("time [s]", train["one_step_t"])])
    for i, (label, x) in enumerate(features):
        sub = fig.add_subplot(len(features), 2, 2 * i + 2)
        edges = np.unique(np.quantile(x, np.linspace(0, 1, 16)))
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        bins = [b for b in range(len(edges) - 1) if np.count_nonzero(which == b) > 1]
        centers = [x[which == b].mean() for b in bins]
        means = [residual[which == b].mean() for b in bins]
        errors = [1.96 * residual[which == b].std() / np.sqrt(np.count_nonzero(which == b)) for b in bins]
        sub.errorbar(centers, means, yerr=errors, fmt="o-", ms=3, color="red", lw=1)
        sub.axhline(0, color="0.5", lw=0.8)
        sub.set_xlabel(label, fontsize=8)
        sub.set_ylabel(f"error in d{states[-1]}/dt", fontsize=8)
        sub.tick_params(labelsize=7)
    fig.suptitle("base model: mean one-step error vs features (fit trajectories)", x=0.73, fontsize=9)
    fig.tight_layout()
    return fig
