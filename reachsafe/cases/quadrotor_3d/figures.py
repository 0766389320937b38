"""The 3-D case's figure: E_spec(d) of the base and the extended model as slices through their 6-D (or 9-D)
sets, x-z (y at the room's centre) and y-z (x at the centre), at rest and flying at 1.5 m/s towards +x, +y and
up (hidden states at their start), with RotorPy's failures of the empirical checks and the falsifier's worst
start projected on them."""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D
from matplotlib.patches import Rectangle

from reachsafe.cases.quadrotor.near_hover import ROOM

SPEEDS = (0.0, 1.5)
POINTS = 121
COLOURS = ("tab:orange", "tab:blue")
LABELS = ("base model", "extended model")
STYLES = {"E_spec_0": ":", "E_spec_d_b": "-"}


def slice_values(sets, d: float, horizontal: int, speed: float, points: int = POINTS):
    """The value of E_spec(d) over a (p, z) plane, p = x (``horizontal`` 0) or y (1), the other horizontal
    position at the room's centre, every velocity ``speed``, hidden states at the middle of the sets' X0 (their
    start): axes and values (points, points)."""
    lo, hi = ROOM
    p = np.linspace(lo[horizontal] - 0.1, hi[horizontal] + 0.1, points)
    z = np.linspace(lo[2] - 0.1, hi[2] + 0.1, points)
    pp, zz = np.meshgrid(p, z, indexing="ij")
    state = 0.5 * (np.array(sets.region_box[0]) + np.array(sets.region_box[1]))
    states = np.tile(state, pp.shape + (1,))
    offsets = sets.system.state_offsets
    centre = 0.5 * (lo[1 - horizontal] + hi[1 - horizontal])
    for axis, offset in enumerate(offsets):
        states[..., offset] = pp if axis == horizontal else zz if axis == 2 else centre
        states[..., offset + 1] = speed
    return p, z, sets.value(states.reshape(-1, len(state)), d).reshape(pp.shape)


def slices_figure(sides, params: str):
    """``sides``: for the base and the extended model, (sets, {set name: d} of ``E_spec_0`` and ``E_spec_d_b``,
    the empirical checks with their ``violating_x0``, the ``Falsification`` or None)."""
    fig, axes = plt.subplots(len(SPEEDS), 2, figsize=(10.0, 4.6 * len(SPEEDS) + 1.6), squeeze=False,
                             layout="constrained")
    lo, hi = ROOM
    for row, speed in enumerate(SPEEDS):
        for horizontal in range(2):
            ax, name = axes[row][horizontal], "xy"[horizontal]
            ax.add_patch(Rectangle((lo[horizontal], lo[2]), hi[horizontal] - lo[horizontal], hi[2] - lo[2],
                                   fill=False, color="0.3", lw=1.2))
            for (sets, at, checks, falsification), colour in zip(sides, COLOURS):
                for key, d in at.items():
                    p, z, value = slice_values(sets, d, horizontal, speed)
                    if (value >= 0).any():
                        ax.contour(p, z, value.T, levels=[0.0], colors=colour, linestyles=STYLES[key],
                                   linewidths=1.6)
                if row == 0:
                    offsets = sets.system.state_offsets
                    failures = np.asarray(checks["E_spec_d_b"]["violating_x0"])
                    if failures.size:
                        ax.scatter(failures[:, offsets[horizontal]], failures[:, offsets[2]], s=16, marker="x",
                                   color=colour, zorder=5)
                    if falsification is not None and falsification.best is not None \
                            and falsification.best.distance > 0:
                        x0 = np.asarray(falsification.best.x0)
                        ax.plot(x0[offsets[horizontal]], x0[offsets[2]], marker="*", ms=13, color=colour, mec="k",
                                zorder=6)
            ax.set(xlabel=f"{name} [m]", ylabel="z [m]", aspect="equal",
                   title=f"{name}-z slice, {'yx'[horizontal]} at the centre,\n"
                         + ("at rest" if speed == 0 else f"every velocity +{speed:g} m/s"))
    handles = []
    for (sets, at, checks, _), colour, label in zip(sides, COLOURS, LABELS):
        for key, d in at.items():
            handles.append(Line2D([], [], color=colour, lw=1.6, ls=STYLES[key],
                                  label=f"{label}: $E_{{spec}}({'0' if key == 'E_spec_0' else f'd^b = {d:.3f}'})$"))
        c = checks["E_spec_d_b"]
        handles.append(Line2D([], [], color=colour, ls="", marker="x",
                              label=f"{label}: RotorPy failures from $E_{{spec}}(d^b)$, {c['violations']} of "
                                    f"{c['executed']} (projected)"))
    handles.append(Line2D([], [], color="0.5", ls="", marker="*", ms=10, mec="k", label="worst start found (d^f)"))
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=8)
    fig.suptitle(f"RotorPy {params} in a room: E_spec(d) through the 6-D sets")
    return fig
