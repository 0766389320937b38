"""Figures of the lane-keeping case: the (x0, theta0) plane with E_spec(d) and the sampled scenarios, the
paper's Figure 6, and a camera frame with the markings the detector took."""

import math

import numpy as np
from matplotlib.lines import Line2D

from reachsafe.sampling import draw

from .world import Camera


def x0_plane_figure(study, result):
    """E_spec(0) and E_spec(d^b) of the controller over X0, with the N scenarios coloured by outcome."""
    import matplotlib.pyplot as plt

    sets = study.model_sets
    d_b = result["d_b"]
    draws = draw(study.get_problem(), result.seed, np.arange(result.n_samples))
    x0 = np.asarray(draws.envs.x0)
    accepted = np.asarray(draws.accepted)
    violating = result.estimates["d_b"].violating
    fig, ax = plt.subplots(figsize=(6.4, 5.0), layout="constrained")
    xs, ts = sets.axes
    ax.contourf(xs, np.degrees(ts), sets.robustness.T, levels=[0.0, max(d_b, 1e-9), np.inf],
                colors=["#fde9a9", "#c7e9c0"], alpha=0.9)
    ax.contour(xs, np.degrees(ts), sets.robustness.T, levels=[0.0], colors="k", linewidths=1.2)
    if d_b > 0:
        ax.contour(xs, np.degrees(ts), sets.robustness.T, levels=[d_b], colors="g", linewidths=1.6)
    groups = [(accepted & ~violating, "#2b8cbe", "safe"), (violating, "#e34a33", "violating"),
              (~accepted, "0.5", "model unsafe (null controller)")]
    for mask, colour, label in groups:
        ax.scatter(x0[mask, 0], np.degrees(x0[mask, 3]), s=4, c=colour, label=f"{label} ({int(mask.sum())})")
    handles, labels = ax.get_legend_handles_labels()
    worst = result.falsification.best if result.falsification is not None else None
    if worst is not None and worst.distance > 0:
        ax.plot(worst.x0[0], np.degrees(worst.x0[3]), marker="*", ms=14, color="#e34a33", mec="k", ls="")
        handles.append(Line2D([], [], marker="*", ms=5, color="#e34a33", mec="k", ls=""))  # legend: x3 below
        labels.append(f"worst pair found, d_f = {worst.distance:.3f} m")
    ax.set_xlabel("x0 (m)")
    ax.set_ylabel("theta0 (degrees)")
    ax.set_title(f"E_spec(0) (black line) and E_spec(d_b = {d_b:.3f} m) (green), N = {result.n_samples}",
                 fontsize=10)
    ax.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, -0.12), ncol=3, fontsize=8, markerscale=3)
    return fig


def figure6_figure(index, model_states, system_states, d_b):
    """The paper's Figure 6: the reach set |x| <= 0.5 (green lines), the contracted reach set |x| <= 0.5 - d^b
    (yellow), the model trajectory inside it (blue) and the system's (dotted red)."""
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.0, 3.4), layout="constrained")
    end = max(model_states[:, 1].max(), system_states[:, 1].max())
    ax.fill_between([0, end], -(0.5 - d_b), 0.5 - d_b, color="#fde68a",
                    label=f"contracted reach set (d_b = {d_b:.3f} m)")
    for edge in (-0.5, 0.5):
        ax.axhline(edge, color="g", lw=1.5)
    ax.plot(model_states[:, 1], model_states[:, 0], "b-", lw=1.8, label="model trajectory")
    ax.plot(system_states[:, 1], system_states[:, 0], "r:", lw=2.2, label="system trajectory (pybullet, camera)")
    ax.set_xlabel("y, along the road (m)")
    ax.set_ylabel("x, lateral (m)")
    ax.set_ylim(-0.7, 0.7)
    ax.set_title(f"scenario {index}: the reach set (green), contracted by d_b (yellow)")
    ax.legend(fontsize=8, loc="lower right")
    return fig


def annotated_frame(image, detection, heading, camera: Camera, true_state=None, scale: int = 4) -> np.ndarray:
    """The camera frame enlarged, with the markings the detector took as the ego lane (red), the other markings
    it found (yellow) and, when given the true state, the ego lane's true markings (thin green)."""
    import cv2

    big = cv2.resize(np.ascontiguousarray(image), None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)

    def line(offset, colour, width):
        along = np.linspace(2.0, 30.0, 60)
        forward = along * math.cos(heading) + offset * math.sin(heading)
        right = -along * math.sin(heading) + offset * math.cos(heading)
        u, v = camera.project(np.stack([forward, -right, np.zeros_like(forward)], -1))
        ok = np.isfinite(u) & (forward > camera.forward + 0.5)
        points = np.stack([(u[ok] + 0.5) * scale, (v[ok] + 0.5) * scale], -1).astype(np.int32)
        if len(points) > 1:
            cv2.polylines(big, [points], False, colour, width)

    if true_state is not None:
        for edge in (-1.5, 1.5):
            line(edge - true_state[0], (60, 200, 60), 1)
    for m in detection.candidates:
        if m not in detection.markings:
            line(m, (250, 220, 40), 2)
    for m in detection.markings:
        line(m, (230, 30, 30), 3)
    text = f"x_hat {detection.offset:+.2f} m" if detection.detected else "lane lost"
    if true_state is not None:
        text += f"  (true {true_state[0]:+.2f} m)"
    cv2.putText(big, text, (8, 24), cv2.FONT_HERSHEY_SIMPLEX, 0.7, (255, 255, 255), 2)
    return big
