"""The quadrotor's Figures 2-3: safe-environment contours over X0 and the largest SPEC witness."""

import numpy as np
from matplotlib.lines import Line2D

from reachsafe.metric import replay
from reachsafe.plotting import figure_grid

from .dynamics import SAFE_Z

SETS = [  # (key, label, colour, line style)
    ("E_S", r"$E_S$ (system, ground truth)", "red", "-"),
    ("E_spec_0", r"$E_{spec}(0)$", "blue", "-"),
    ("E_spec_d_a2", r"$E_{spec}(d^{a2})$", "magenta", "-"),
    ("E_spec_d_b", r"$E_{spec}(d^{b})$", "green", "-"),
    ("E_spec_d_b_informative", r"$E_{spec}(d^{b})$, running max", "green", ":"),
]


def quadrotor_figure(study, result):
    """Figure 2/3: zero level sets of V_H over X0 for the system and the tightened models, the walls, and the
    initial states of the SPEC witnesses (system violations); beside it the model and system altitude of the
    largest witness."""
    from .study import X0_HI, X0_LO
    sets, truth = study.model_sets, study.system_sets
    z, v = sets.grid_spec.axes()
    witnesses = result.estimates["d_b"].witnesses
    fig, axes = figure_grid(2 if witnesses else 1)
    ax = axes[0]
    ax.axvspan(z[0], SAFE_Z[0], color="0.85")
    ax.axvspan(SAFE_Z[1], z[-1], color="0.85")
    for wall in SAFE_Z:
        ax.axvline(wall, color="k", lw=1.2)
    (zl, vl), (zh, vh) = X0_LO, X0_HI
    ax.plot([zl, zh, zh, zl, zl], [vl, vl, vh, vh, vl], color="0.4", ls="--", lw=0.8)
    handles = []
    for key, label, colour, style in SETS:
        if key not in result.areas:
            continue
        d = 0.0 if key in ("E_S", "E_spec_0") else result.distances[key.removeprefix("E_spec_")]
        values = (truth if key == "E_S" else sets).tube(d).values[-1]
        ax.contour(z, v, np.asarray(values).T, levels=[0.0], colors=colour, linestyles=style, linewidths=1.8)
        handles.append(Line2D([], [], color=colour, ls=style, lw=1.8,
                              label=f"{label}: {100 * result.areas[key]:.1f}% of X0"))
    shown = np.array([w.x0 for w in witnesses[:100]]).reshape(-1, 2)
    if len(shown):
        ax.scatter(shown[:, 0], shown[:, 1], s=9, color="k", zorder=5)
        handles.append(Line2D([], [], color="k", marker="o", ls="", ms=3,
                              label=f"SPEC witnesses (first {len(shown)} of {len(witnesses)})"))
    s = result.settings
    ax.set(xlim=(0.3, 2.7), ylim=(-3.3, 4.3), xlabel="altitude z [m]", ylabel=r"vertical velocity $v_z$ [m/s]",
           title=(f"{s['case']}: $k_M$={s['k_model']:.1f}, $k_S$={s['k_system']:.0f}; "
                  f"$d^a$={result['d_a']:.2f}, $d^{{a2}}$={result['d_a2']:.2f}, $d^b$={result['d_b']:.2f}"))
    ax.legend(handles=handles, loc="lower left", fontsize=7.5, framealpha=0.9)
    if witnesses:
        w = witnesses[0]
        y_model, y_system, _ = replay(study.get_problem(), study.system, result.estimates["d_b"], w.index)
        dt = sets.system.dt
        t = np.arange(len(y_model)) * dt
        ax2 = axes[1]
        ax2.axhspan(-1, SAFE_Z[0], color="0.85")
        ax2.axhspan(SAFE_Z[1], 4, color="0.85")
        ax2.plot(t, y_model[:, 0], color="blue", label="model (abstraction)")
        ax2.plot(t, y_system[:, 0], color="red", label="system")
        if w.violation_time >= 0:
            ax2.axvline(w.violation_time * dt, color="k", ls=":", lw=1, label="first violation")
        lo, hi = np.nanmin([y_model.min(), y_system.min()]), np.nanmax([y_model.max(), y_system.max()])
        ax2.set(ylim=(lo - 0.2, hi + 0.2), xlabel="time [s]", ylabel="altitude z [m]",
                title=f"largest witness: x0=({w.x0[0]:.2f}, {w.x0[1]:.2f}), $d_i$={w.distance:.3f}")
        ax2.legend(fontsize=8)
    fig.tight_layout()
    return fig
