"""Figures computed from results, for any system and study: 2-D slices of E_spec(d) with witnesses and
trajectories, the area of E_spec(d) against d, a falsification's convergence, what identification finds in a
log, and layout helpers that the case packages' own figures use.

Examples
--------
>>> from reachsafe import plot
>>> sorted(plot.__all__)
['area_curve_figure', 'convergence_figure', 'slice_figure']
"""

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.lines import Line2D

from reachsafe.errors import ReachsafeError
from reachsafe.levelset import margin_on_grid

__all__ = ["area_curve_figure", "convergence_figure", "slice_figure"]

def figure_grid(ncols: int = 1, width: float = 6.2, height: float = 5.2):
    """A row of ``ncols`` axes: (figure, list of axes)."""
    fig, axes = plt.subplots(1, ncols, figsize=(width * ncols, height), squeeze=False)
    return fig, list(axes[0])


def slice_figure(sets, distances, dims=(0, 1), at=None, witnesses=(), trajectories=(), title=None):
    """E_spec(d) of any model on a 2-D slice: for each d in ``distances`` (name -> d), the zero level set of
    the re-solved V_H in state dimensions ``dims`` with the others fixed at the nodes nearest ``at`` (a full
    state; default: the middle of the region); the spec's failure set (grey), the region X0 (dashed), the
    initial states of ``witnesses`` and the ``trajectories`` (arrays (T, n_x)), projected on the slice. For a
    spec whose sets move, the failure set drawn is the one at t = 0.

    Parameters
    ----------
    sets : ModelSafeSets
    distances : dict
        Label -> d.
    dims : (int, int)
    at : array (n_x,), optional
    witnesses : sequence of Witness
    trajectories : sequence of arrays (T, n_x)
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure

    Raises
    ------
    ReachsafeError
        ``dims`` that are not two different dimensions of the grid.

    Examples
    --------
    >>> import tempfile
    >>> from reachsafe.cases.examples import quadrotor_level_sets
    >>> from reachsafe.plot import slice_figure
    >>> model_sets = quadrotor_level_sets()
    >>> figure = slice_figure(model_sets, {"0": 0.0, "0.2": 0.2})
    >>> figure.savefig(tempfile.mkdtemp() + "/slice.png")
    """
    grid = sets.grid_spec
    axes = grid.axes()
    i, j = dims
    if not (0 <= i < grid.ndim and 0 <= j < grid.ndim and i != j):
        raise ReachsafeError(f"dims {dims} must be two different state dimensions of the {grid.ndim}-D grid")
    index = _slice(sets, dims, at)
    names = grid.names or tuple(f"x{n}" for n in range(grid.ndim))
    fig, (ax,) = figure_grid(1, 6.4, 5.4)
    handles = _failure_set_and_region(ax, sets, dims, index)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for k, (label, d) in enumerate(distances.items()):
        values = np.asarray(sets.tube(d).values[-1])[index]
        colour = colours[k % len(colours)]
        ax.contour(axes[i], axes[j], values.T if i < j else values, levels=[0.0], colors=colour, linewidths=1.8)
        handles.append(Line2D([], [], color=colour, lw=1.8, label=f"boundary of $E_{{spec}}$({label}: d = {d:.3g})"))
    if len(witnesses):
        x0 = np.array([w.x0 for w in witnesses])
        ax.scatter(x0[:, i], x0[:, j], s=9, color="k", zorder=5)
        handles.append(Line2D([], [], color="k", marker="o", ls="", ms=3, label=f"witnesses ({len(x0)})"))
    for trajectory in trajectories:
        trajectory = np.asarray(trajectory)
        ax.plot(trajectory[:, i], trajectory[:, j], color="k", lw=0.8, alpha=0.7)
    fixed = ", ".join(f"{names[n]} = {axes[n][index[n]]:.3g}" for n in range(grid.ndim) if n not in dims)
    ax.set(xlabel=names[i], ylabel=names[j], title=title or (f"slice at {fixed}" if fixed else "safe sets"))
    ax.legend(handles=handles, fontsize=7.5, loc="best", framealpha=0.9)
    fig.tight_layout()
    return fig


def _slice(sets, dims, at) -> tuple:
    """The grid index of the slice through the nodes nearest ``at`` (default: the middle of the region) in the
    dimensions other than ``dims``."""
    grid = sets.grid_spec
    axes = grid.axes()
    centre = np.array([a[np.flatnonzero(np.any(sets.region, axis=tuple(k for k in range(grid.ndim) if k != n)))]
                       .mean() for n, a in enumerate(axes)])
    at = centre if at is None else np.asarray(at, dtype=float)
    return tuple(slice(None) if n in dims else int(np.argmin(np.abs(axes[n] - at[n]))) for n in range(grid.ndim))


def _failure_set_and_region(ax, sets, dims, index) -> list:
    """The spec's failure set at t = 0 (grey) and the region X0 (dashed) on the slice; returns the legend's
    handles."""
    grid, (i, j) = sets.grid_spec, dims
    axes = grid.axes()
    margin = np.asarray(margin_on_grid(sets.spec, sets.system, sets.grid))
    margin = (margin if margin.ndim == grid.ndim else margin[0])[index]  # a moving spec: its sets at t = 0
    margin = margin.T if i > j else margin
    ax.contourf(axes[i], axes[j], margin.T, levels=[-np.inf, 0.0], colors=["0.85"])
    region = sets.region[index].T if i < j else sets.region[index]
    ax.contour(axes[i], axes[j], region.astype(float), levels=[0.5], colors="0.3", linestyles="--", linewidths=0.8)
    return [Line2D([], [], color="0.6", lw=6, label="failure set at t = 0 (margin <= 0)")]


def area_curve_figure(result):
    """Certified area of E_spec(d) against d (fraction of X0), with each estimated metric marked: how much of
    the environment set each distance leaves.

    Parameters
    ----------
    result : StudyResult

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> from reachsafe import run_study
    >>> from reachsafe.cases.examples import quadrotor_study
    >>> from reachsafe.plot import area_curve_figure
    >>> study = quadrotor_study()
    >>> figure = area_curve_figure(run_study(study, 50))
    >>> len(figure.axes)
    1
    """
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


def convergence_figure(result):
    """The largest distance found against system executions: the falsifier's best d^f (its trace) beside
    Algorithm 1's i.i.d. samples at the same budget (the running maximum of the d_i of d^b's samples, one
    execution per sample with a controller).

    Parameters
    ----------
    result : StudyResult
        A run with a falsification (``RunSettings(falsify=budget)``).

    Returns
    -------
    matplotlib.figure.Figure

    Examples
    --------
    >>> from reachsafe import RunSettings, run_study
    >>> from reachsafe.cases.examples import quadrotor_study
    >>> from reachsafe.plot import convergence_figure
    >>> study = quadrotor_study()
    >>> figure = convergence_figure(run_study(study, 50, RunSettings(falsify=40)))
    >>> len(figure.axes)
    1
    """
    fig, (ax,) = figure_grid(1, 6.0, 4.2)
    trace = result.falsification.trace
    executions = [0] + [t["executions"] for t in trace]
    ax.step(executions, [0.0] + [t["d_f"] for t in trace], where="post", color="C3",
            label=f"falsifier ({result.falsification.method}): d_f = {result.falsification.value:.3f}")
    spec = result.estimates["d_b"]
    sampled = np.maximum.accumulate(spec.distances[spec.accepted]) if spec.accepted.any() else np.zeros(0)
    budget = max(executions[-1], 1)
    shown = sampled[:budget]
    ax.step(np.arange(1, len(shown) + 1), shown, where="post", color="C2",
            label=f"i.i.d. samples (Algorithm 1): {shown[-1] if len(shown) else 0.0:.3f} after {len(shown)}")
    ax.axhline(spec.value, color="C2", ls=":", lw=1, label=f"d_b over all N = {spec.n_samples}: {spec.value:.3f}")
    ax.set(xlabel="system executions", ylabel="largest SPEC distance found", xlim=(0, budget),
           title=f"{result.name}: worst pair found against executions")
    ax.legend(fontsize=8, loc="lower right")
    fig.tight_layout()
    return fig


def _curves(report, control: str) -> list:
    """The curves over ``control`` the report names: a named effect's (with its band, however wide), or two
    confounded effects' together where the data determine it."""
    named = [e["curve"] for e in report.effects if "curve" in e and e["curve"]["input"] == control]
    return named + [g["curve"] for g in report.confounded
                    if "curve" in g and g["curve"]["input"] == control and g["curve"]["determined"]]


def identification_figure(report, details: dict):
    """What the model gets wrong and what fixes it (``reachsafe.identification.identify_log``): (left) the
    held-out window the base model predicts worst in the spec's output, measured against base and extended
    rollouts; (right) the base model's mean one-step error in the rate of its last state on the fit
    trajectories against candidate features (each state, each control, each logged signal, time), with 95 %
    intervals, and on a control's panel the error a named curve over it removes (minus what it adds to the
    model's), with its band."""
    base, extended, train = details["baseline"], details["extended"], details["training_baseline"]
    fig = plt.figure(figsize=(12, 6.4 + 1.2 * len(details.get("signals", ()))))
    ax = fig.add_subplot(1, 2, 1)
    worst = int(np.argmax(base["window_sup_error"]))
    t = np.arange(base["window_measured"].shape[1]) * details["dt"]
    ax.plot(t, base["window_measured"][worst], color="k", lw=1, label="measured (held out)")
    ax.plot(t, base["window_simulated"][worst], color="red", label="base model")
    ax.plot(t, extended["window_simulated"][worst], color="green", ls="--", label="extended model")
    names = ", ".join(e["name"] for e in report.effects) or "none"
    states = details["states"]
    ax.set(xlabel="time in window [s]", ylabel=states[details["output"]],
           title=f"worst held-out window; effects named: {names}")
    ax.legend(fontsize=8)
    residual = train["one_step_residual"][:, -1] / details["dt"]
    u = train["one_step_u"].reshape(len(residual), -1)
    inputs = (*details["controls"], *details.get("signals", ()))  # the signals follow the controls
    features = ([(name, train["one_step_state"][:, j]) for j, name in enumerate(states)]
                + [(name, u[:, j]) for j, name in enumerate(inputs)] + [("time [s]", train["one_step_t"])])
    for i, (label, x) in enumerate(features):
        sub = fig.add_subplot(len(features), 2, 2 * i + 2)
        edges = np.unique(np.quantile(x, np.linspace(0, 1, 16)))
        which = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        bins = [b for b in range(len(edges) - 1) if np.count_nonzero(which == b) > 1]
        centers = [x[which == b].mean() for b in bins]
        means = [residual[which == b].mean() for b in bins]
        errors = [1.96 * residual[which == b].std() / np.sqrt(np.count_nonzero(which == b)) for b in bins]
        sub.errorbar(centers, means, yerr=errors, fmt="o-", ms=3, color="red", lw=1)
        for curve in _curves(report, label):
            removed, value = -np.array(curve["added"]), np.array(curve["value"])  # the error the curve removes
            lo, hi = (removed - np.array(curve["band"])[:, k] + value for k in (1, 0))
            sub.plot(curve["x"], removed, color="green", lw=1.2, label="the error the named curve removes (95 % band)")
            sub.fill_between(curve["x"], lo, hi, color="green", alpha=0.25, lw=0)
            sub.legend(fontsize=7, loc="best")
        sub.axhline(0, color="0.5", lw=0.8)
        sub.set_xlabel(label, fontsize=8)
        sub.set_ylabel(f"error in d{states[-1]}/dt", fontsize=8)
        sub.tick_params(labelsize=7)
    fig.suptitle("base model: mean one-step error vs features (fit trajectories)", x=0.73, fontsize=9)
    fig.tight_layout()
    return fig
