"""The quadrotor's Figures 2-3: safe-environment contours over X0 and the largest SPEC witness."""

import numpy as np
from matplotlib.lines import Line2D

from reachsafe.metrics import replay
from reachsafe.plot import figure_grid

from .dynamics import SAFE_Z

SETS = [  # (key, label, colour, line style)
    ("E_S", r"$E_S$ (system, ground truth)", "red", "-"),
    ("E_spec_0", r"$E_{spec}(0)$", "blue", "-"),
    ("E_spec_d_a2", r"$E_{spec}(d^{a2})$", "magenta", "-"),
    ("E_spec_d_b", r"$E_{spec}(d^{b})$", "green", "-"),
    ("E_spec_d_b_informative", r"$E_{spec}(d^{b})$, running max", "green", ":"),
    ("E_spec_d_f", r"$E_{spec}(\max(d^b, d^f))$, falsified", "orange", "--"),
]


def quadrotor_figure(study, result):
    """Figure 2/3: zero level sets of V_H over X0 for the system and the tightened models, the walls, and the
    initial states of the SPEC witnesses (system violations); beside it the model and system altitude of the
    largest witness, and, with a falsification, of the worst pair it found (its x0 a star)."""
    sets, truth = study.model_sets, study.system_sets
    z, v = sets.grid_spec.axes()
    witnesses = result.estimates["d_b"].witnesses
    worst = result.falsification.best if result.falsification is not None else None
    worst = worst if worst is not None and worst.distance > 0 else None
    fig, axes = figure_grid(1 + bool(witnesses) + (worst is not None))
    ax = axes[0]
    ax.axvspan(z[0], SAFE_Z[0], color="0.85")
    ax.axvspan(SAFE_Z[1], z[-1], color="0.85")
    for wall in SAFE_Z:
        ax.axvline(wall, color="k", lw=1.2)
    (zl, vl), (zh, vh) = sets.region_box
    ax.plot([zl, zh, zh, zl, zl], [vl, vl, vh, vh, vl], color="0.4", ls="--", lw=0.8)
    handles = []
    for key, label, colour, style in SETS:
        if key not in result.areas:
            continue
        d = 0.0 if key in ("E_S", "E_spec_0") else result.distances[key.removeprefix("E_spec_")]
        if key == "E_spec_d_f":
            d = max(d, result.distances["d_b"])
        values = (truth if key == "E_S" else sets).tube(d).values[-1]
        ax.contour(z, v, np.asarray(values).T, levels=[0.0], colors=colour, linestyles=style, linewidths=1.8)
        handles.append(Line2D([], [], color=colour, ls=style, lw=1.8,
                              label=f"{label}: {100 * result.areas[key]:.1f}% of X0"))
    shown = np.array([w.x0 for w in witnesses[:100]]).reshape(-1, 2)
    if len(shown):
        ax.scatter(shown[:, 0], shown[:, 1], s=9, color="k", zorder=5)
        handles.append(Line2D([], [], color="k", marker="o", ls="", ms=3,
                              label=f"SPEC witnesses (first {len(shown)} of {len(witnesses)})"))
    if worst is not None:
        ax.scatter([worst.x0[0]], [worst.x0[1]], s=90, marker="*", color="orange", edgecolor="k", zorder=6)
        handles.append(Line2D([], [], color="orange", marker="*", markeredgecolor="k", ls="", ms=10,
                              label=f"worst pair found (falsification): $d^f$={worst.distance:.3f}"))
    s = result.settings
    ax.set(xlim=(0.3, 2.7), ylim=(-3.3, 4.3), xlabel="altitude z [m]", ylabel=r"vertical velocity $v_z$ [m/s]",
           title=(f"{s['case']}: $k_M$={s['k_model']:.1f}, $k_S$={s['k_system']:.0f}; "
                  f"$d^a$={result['d_a']:.2f}, $d^{{a2}}$={result['d_a2']:.2f}, $d^b$={result['d_b']:.2f}"))
    ax.legend(handles=handles, loc="lower left", fontsize=7.5, framealpha=0.9)
    panels = iter(axes[1:])
    if witnesses:
        w = witnesses[0]
        y_model, y_system, _ = replay(study.get_problem(), study.system, result.estimates["d_b"], w.index)
        _altitudes(next(panels), y_model, y_system, w.violation_time, sets.system.dt,
                   f"largest SPEC witness: x0=({w.x0[0]:.2f}, {w.x0[1]:.2f}), $d_i$={w.distance:.3f}")
    if worst is not None:
        _altitudes(next(panels), np.asarray(worst.model_outputs), np.asarray(worst.system_outputs),
                   worst.violation_time, sets.system.dt,
                   f"worst pair found: x0=({worst.x0[0]:.2f}, {worst.x0[1]:.2f}), $d^f$={worst.distance:.3f}")
    fig.tight_layout()
    return fig


def _altitudes(ax, y_model, y_system, violation_time: int, dt: float, title: str):
    """The model's and the system's altitude over time, the walls and the first violation."""
    t = np.arange(len(y_model)) * dt
    ax.axhspan(-1, SAFE_Z[0], color="0.85")
    ax.axhspan(SAFE_Z[1], 4, color="0.85")
    ax.plot(t, y_model[:, 0], color="blue", label="model (abstraction)")
    ax.plot(t, y_system[:, 0], color="red", label="system")
    if violation_time >= 0:
        ax.axvline(violation_time * dt, color="k", ls=":", lw=1, label="first violation")
    lo, hi = np.nanmin([y_model.min(), y_system.min()]), np.nanmax([y_model.max(), y_system.max()])
    ax.set(ylim=(lo - 0.2, hi + 0.2), xlabel="time [s]", ylabel="altitude z [m]", title=title)
    ax.legend(fontsize=8)
