"""The loop's figure: the sets E_spec(0) and E_spec(d^b) of the base and the extended model over X0, and the
states from which RotorPy violated the spec in the empirical checks."""

import numpy as np
from matplotlib.lines import Line2D

from reachsafe.cases.quadrotor import SAFE_Z, X0_HI, X0_LO
from reachsafe.plot import figure_grid

COLOURS = ("tab:orange", "tab:blue")
LABELS = ("base model", "extended model")


def loop_figure(sides, grid, params, worst=(None, None)):
    """``sides``: for the base and the extended model, (E_spec(0) mask, E_spec(d_b) mask, d_b, check from
    E_spec(0), check from E_spec(d_b)) over the (z, v_z) grid; ``worst``: for each, the falsification's worst
    pair (a ``FalsificationWitness`` with a violation) or None, its x0 drawn as a star."""
    z, v = grid.axes()
    fig, axes = figure_grid(2, width=6.0)
    titles = ("from $E_{spec}(0)$ under $U_\\phi(e)$", "from $E_{spec}(d^b)$ under $U_\\phi(e; d^b)$")
    for ax, label in zip(axes, titles):
        ax.axvspan(z[0], SAFE_Z[0], color="0.85")
        ax.axvspan(SAFE_Z[1], z[-1], color="0.85")
        (zl, vl), (zh, vh) = X0_LO, X0_HI
        ax.plot([zl, zh, zh, zl, zl], [vl, vl, vh, vh, vl], color="0.4", ls="--", lw=0.8)
        ax.set(xlim=(0.3, 2.7), ylim=(-3.3, 4.3), xlabel="altitude z [m]", ylabel=r"vertical velocity $v_z$ [m/s]",
               title=f"RotorPy {params}: runs {label}")
    handles = [[], []]
    for (mask_0, mask_d, d, check_0, check_d), colour, name in zip(sides, COLOURS, LABELS):
        panels = ((axes[0], mask_0, check_0, "$E_{spec}(0)$"),
                  (axes[1], mask_d, check_d, f"$E_{{spec}}(d^b)$, $d^b$ = {d:.3f} m"))
        for k, (ax, mask, check, what) in enumerate(panels):
            if mask.any():
                ax.contour(z, v, mask.T.astype(float), levels=[0.5], colors=colour, linewidths=1.8)
            failures = np.asarray(check["violating_x0"]).reshape(-1, 2)
            if len(failures):
                ax.scatter(failures[:, 0], failures[:, 1], s=14, marker="x", color=colour, zorder=5)
            handles[k].append(Line2D([], [], color=colour, lw=1.8, marker="x", ms=5,
                                     label=f"{name}: {what}; RotorPy failures {check['violations']} of "
                                           f"{check['executed']}"))
    for pair, colour, name in zip(worst, COLOURS, LABELS):
        if pair is not None and pair.distance > 0:
            axes[1].plot(*pair.x0[:2], marker="*", ms=14, color=colour, mec="k", zorder=6)
            handles[1].append(Line2D([], [], color=colour, ls="", marker="*", ms=10, mec="k",
                                     label=f"{name}: worst pair found, $d^f$ = {pair.distance:.3f} m"))
    for ax, h in zip(axes, handles):
        ax.legend(handles=h, loc="lower left", fontsize=7.5, framealpha=0.9)
    fig.tight_layout()
    return fig
