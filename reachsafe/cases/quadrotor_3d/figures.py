"""The 3-D case's figure: E_spec(d) as slices through the 6-D set, x-z (y at the room's centre) and y-z (x at the
centre), at rest and flying at 1.5 m/s towards +x, +y and up, with RotorPy's failures of the empirical checks
and the falsifier's worst start."""

import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from reachsafe.cases.quadrotor.near_hover import ROOM
from reachsafe.plot import figure_grid

SPEED = 1.5
POINTS = 121
COLOURS = {"E_spec_0": "tab:orange", "E_spec_d_b": "tab:blue", "E_spec_d_f": "tab:red"}


def slice_values(sets, d: float, horizontal: int, speed: float, points: int = POINTS):
    """The value of E_spec(d) over a (p, z) plane, p = x (``horizontal`` 0) or y (1), the other horizontal
    position at the room's centre, every velocity ``speed``: axes and values (points, points)."""
    (lo, hi) = ROOM
    p = np.linspace(lo[horizontal] - 0.1, hi[horizontal] + 0.1, points)
    z = np.linspace(lo[2] - 0.1, hi[2] + 0.1, points)
    pp, zz = np.meshgrid(p, z, indexing="ij")
    states = np.zeros(pp.shape + (6,))
    states[..., 1::2] = speed
    states[..., 2 * (1 - horizontal)] = 0.5 * (lo[1 - horizontal] + hi[1 - horizontal])
    states[..., 2 * horizontal], states[..., 4] = pp, zz
    return p, z, sets.value(states.reshape(-1, 6), d).reshape(pp.shape)


def slices_figure(sets, at: dict, checks: dict, falsification, params: str):
    """``at``: set name -> d; ``checks``: the empirical checks (``E_spec_0``, ``E_spec_d_b``) with their
    ``violating_x0``; ``falsification``: a ``Falsification`` or None."""
    fig, axes = figure_grid(2, width=5.6)
    (lo, hi) = ROOM
    handles = []
    for horizontal, ax in enumerate(axes):
        name = "xy"[horizontal]
        ax.add_patch(Rectangle((lo[horizontal], lo[2]), hi[horizontal] - lo[horizontal], hi[2] - lo[2], fill=False,
                               color="0.3", lw=1.2))
        for key, d in at.items():
            for speed, style in ((0.0, "-"), (SPEED, "--")):
                p, z, value = slice_values(sets, d, horizontal, speed)
                if (value >= 0).any():
                    ax.contour(p, z, value.T, levels=[0.0], colors=COLOURS[key], linestyles=style, linewidths=1.6)
        for key, marker in (("E_spec_0", "x"), ("E_spec_d_b", "+")):
            failures = np.asarray(checks[key]["violating_x0"]).reshape(-1, 6)
            if len(failures):
                ax.scatter(failures[:, 2 * horizontal], failures[:, 4], s=16, marker=marker, color=COLOURS[key],
                           zorder=5)
        if falsification is not None and falsification.best is not None and falsification.best.distance > 0:
            x0 = np.asarray(falsification.best.x0)
            ax.plot(x0[2 * horizontal], x0[4], marker="*", ms=13, color="tab:red", mec="k", zorder=6)
        ax.set(xlabel=f"{name} [m]", ylabel="z [m]", aspect="equal",
               title=f"RotorPy {params}: the {name}-z slice ({'yx'[horizontal]} at the centre)")
    for key, d in at.items():
        handles.append(Line2D([], [], color=COLOURS[key], lw=1.6,
                              label=f"$E_{{spec}}({d:.3f})$" + {"E_spec_0": "", "E_spec_d_b": ", $d^b$",
                                                                "E_spec_d_f": ", max($d^b$, $d^f$)"}[key]))
    handles += [Line2D([], [], color="0.3", lw=1.6, ls="-", label="at rest"),
                Line2D([], [], color="0.3", lw=1.6, ls="--", label=f"every velocity +{SPEED:g} m/s"),
                Line2D([], [], color="0.3", ls="", marker="x", label="RotorPy failures (projected)")]
    axes[1].legend(handles=handles, loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    fig.tight_layout()
    return fig
