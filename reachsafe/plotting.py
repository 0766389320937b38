"""Figures computed from results: the safe-environment contours of the paper's Figures 2-3 and the running
example's E_spec fractions."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

QUADROTOR_SETS = [  # (key, label, colour, line style)
    ("E_S", r"$E_S$ (system, ground truth)", "red", "-"),
    ("E_spec_0", r"$E_{spec}(0)$", "blue", "-"),
    ("E_spec_d_a2", r"$E_{spec}(d^{a2})$", "magenta", "-"),
    ("E_spec_d_b", r"$E_{spec}(d^{b})$", "green", "-"),
    ("E_spec_d_b_informative", r"$E_{spec}(d^{b})$, running max", "green", ":"),
]


def quadrotor_figure(out: dict, witness_trajectory=None):
    """Figure 2/3: zero level sets of V_H over X0 for the system and the tightened models, avoid boundaries,
    and the initial states of the SPEC witnesses (system violations); optionally the model and system
    altitude of the largest witness. ``out`` is what ``reachsafe.cases.quadrotor.run_case`` returns."""
    r, grid = out["results"], out["grid"]
    z, v = grid.axes()
    ncols = 2 if witness_trajectory is not None else 1
    fig, axes = plt.subplots(1, ncols, figsize=(6.2 * ncols, 5.2), squeeze=False)
    ax = axes[0, 0]
    ax.axvspan(z[0], 0.5, color="0.85")
    ax.axvspan(2.5, z[-1], color="0.85")
    ax.axvline(0.5, color="k", lw=1.2)
    ax.axvline(2.5, color="k", lw=1.2)
    ax.plot([0.5, 2.5, 2.5, 0.5, 0.5], [-3, -3, 4, 4, -3], color="0.4", ls="--", lw=0.8)
    handles = []
    for key, label, colour, style in QUADROTOR_SETS:
        ax.contour(z, v, np.asarray(out["values"][key]).T, levels=[0.0], colors=colour, linestyles=style,
                   linewidths=1.8)
        area = r["area"][key]
        handles.append(Line2D([], [], color=colour, ls=style, lw=1.8, label=f"{label}: {100 * area:.1f}% of X0"))
    x0 = np.array([w["x0"] for w in r["witnesses"]]).reshape(-1, 2)
    if len(x0):
        ax.scatter(x0[:, 0], x0[:, 1], s=9, color="k", zorder=5)
        handles.append(Line2D([], [], color="k", marker="o", ls="", ms=3,
                              label=f"SPEC witnesses (first {len(x0)} of {r['counts']['spec']['n_witnesses']})"))
    ax.set(xlim=(0.3, 2.7), ylim=(-3.3, 4.3), xlabel="altitude z [m]", ylabel=r"vertical velocity $v_z$ [m/s]",
           title=(f"{r['case']}: $k_M$={r['k_model']:.1f}, $k_S$={r['k_system']:.0f}; "
                  f"$d^a$={r['d_a']:.2f}, $d^{{a2}}$={r['d_a2']:.2f}, $d^b$={r['d_b']:.2f}"))
    ax.legend(handles=handles, loc="lower left", fontsize=7.5, framealpha=0.9)
    if witness_trajectory is not None:
        y_model, y_system, witness = witness_trajectory
        t = np.arange(len(y_model)) * 0.01
        ax2 = axes[0, 1]
        ax2.axhspan(-1, 0.5, color="0.85")
        ax2.axhspan(2.5, 4, color="0.85")
        ax2.plot(t, y_model[:, 0], color="blue", label="model (abstraction)")
        ax2.plot(t, y_system[:, 0], color="red", label="system")
        if witness["violation_time"] >= 0:
            ax2.axvline(witness["violation_time"] * 0.01, color="k", ls=":", lw=1, label="first violation")
        lo, hi = min(y_model.min(), y_system.min()), max(y_model.max(), y_system.max())
        ax2.set(ylim=(lo - 0.2, hi + 0.2), xlabel="time [s]", ylabel="altitude z [m]",
                title=f"largest witness: x0=({witness['x0'][0]:.2f}, {witness['x0'][1]:.2f}), "
                      f"$d_i$={witness['distance']:.3f}")
        ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig


def running_example_figure(results: dict, curve: dict):
    """E_spec(d) fraction of targets versus d, with the system's ground truth and the two metrics marked."""
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.plot(curve["d"], curve["fraction"], color="blue", label=r"$E_{spec}(d)$ (model, reach ball shrunk by d)")
    ax.axhline(results["E_spec_fraction"]["system"], color="red", ls="--", label=r"$E_S$ (system, ground truth)")
    for key, colour, name in (("d_a", "magenta", r"$d^a$"), ("d_b", "green", r"$d^b$")):
        ax.axvline(results[key], color=colour, ls=":", label=f"{name} = {results[key]:.3f}")
    ax.set(xlabel="distance d", ylabel="fraction of targets $x_1^*$ in [-4, 4]", ylim=(0, 1.05),
           title="Running example: safe targets under each metric")
    ax.legend(fontsize=8)
    fig.tight_layout()
    return fig


def identification_figure(report: dict, details: dict):
    """What the model gets wrong and what fixes it: (left) the held-out window the base model predicts worst,
    measured against base and extended rollouts; (right) the base model's mean one-step v_z residual on the
    fit flights against candidate features (v_z, z, u, time in flight), with 95 % intervals."""
    base, extended, train = details["baseline"], details["extended"], details["training_baseline"]
    fig = plt.figure(figsize=(12, 6.4))
    ax = fig.add_subplot(1, 2, 1)
    worst = int(np.argmax(base["window_sup_error"]))
    t = np.arange(base["window_measured"].shape[1]) * details["dt"]
    ax.plot(t, base["window_measured"][worst], color="k", lw=1, label="measured (held out)")
    ax.plot(t, base["window_simulated"][worst], color="red", label="base model")
    ax.plot(t, extended["window_simulated"][worst], color="green", ls="--", label="extended model")
    names = ", ".join(e["name"] for e in report["effects"]) or "none"
    ax.set(xlabel="time in window [s]", ylabel="altitude z [m]",
           title=f"worst held-out window; effects named: {names}")
    ax.legend(fontsize=8)
    residual = train["one_step_residual"][:, 1] / details["dt"]
    features = [("v_z [m/s]", train["one_step_state"][:, 1]), ("z [m]", train["one_step_state"][:, 0]),
                ("u", train["one_step_u"]), ("time in flight [s]", train["one_step_t"])]
    for i, (label, x) in enumerate(features):
        sub = fig.add_subplot(4, 2, 2 * i + 2)
        edges = np.unique(np.quantile(x, np.linspace(0, 1, 16)))
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        bins = [b for b in range(len(edges) - 1) if np.count_nonzero(which == b) > 1]
        centers = [x[which == b].mean() for b in bins]
        means = [residual[which == b].mean() for b in bins]
        errors = [1.96 * residual[which == b].std() / np.sqrt(np.count_nonzero(which == b)) for b in bins]
        sub.errorbar(centers, means, yerr=errors, fmt="o-", ms=3, color="red", lw=1)
        sub.axhline(0, color="0.5", lw=0.8)
        sub.set_xlabel(label, fontsize=8)
        sub.set_ylabel(r"$\Delta\dot v_z$ [m/s²]", fontsize=8)
        sub.tick_params(labelsize=7)
    fig.suptitle("base model: mean one-step acceleration error vs features (fit flights)", x=0.73, fontsize=9)
    fig.tight_layout()
    return fig
