"""Where in scenario space a system fails, in a sentence: a shallow decision tree (CART, Gini impurity) over
named scenario features, read out as the rule that predicts a violation, with its accuracy."""

import dataclasses

import numpy as np

from reachsafe.errors import ReachsafeError

MAX_THRESHOLDS = 256
"""Candidate thresholds per feature (quantiles), enough for a shallow tree on thousands of samples."""


@dataclasses.dataclass(frozen=True)
class Rule:
    sentence: str
    accuracy: float
    """Fraction of the samples the tree classifies correctly."""
    baseline_accuracy: float
    """Accuracy of always predicting the majority class: the tree must beat it to say anything."""
    leaves: list
    """(conditions, samples, violations) per leaf."""


def decision_rule(features: dict, labels, depth: int = 2, min_leaf: int = 10) -> Rule:
    """Fit a tree of at most ``depth`` splits on ``features`` (name -> (N,) array) to ``labels`` (N,) bool
    (True: violation) and describe the leaves that predict a violation."""
    names = list(features)
    x = np.column_stack([np.asarray(features[n], dtype=float) for n in names]) if names else np.zeros((0, 0))
    y = np.asarray(labels, dtype=bool)
    if x.shape[0] != y.shape[0] or y.size == 0:
        raise ReachsafeError(f"decision rule: {x.shape[0]} feature rows for {y.size} labels")
    leaves = []
    _grow(x, y, names, np.arange(y.size), [], depth, min_leaf, leaves)
    correct = sum(max(v, n - v) for _, n, v in leaves)
    accuracy = correct / y.size
    baseline = max(y.mean(), 1 - y.mean())
    failing = [(c, n, v) for c, n, v in leaves if 2 * v > n]
    if not failing:
        sentence = f"no region of the scenario space has mostly violations ({int(y.sum())} of {y.size} violate)"
    else:
        parts = [(" and ".join(c) or "everywhere") + f" ({v} of {n} violate)" for c, n, v in failing]
        sentence = f"violations happen where {' or where '.join(parts)}"
    sentence += f"; the rule is right for {100 * accuracy:.1f} % of the samples (majority class alone: " \
                f"{100 * baseline:.1f} %)"
    return Rule(sentence, float(accuracy), float(baseline), [(list(c), int(n), int(v)) for c, n, v in leaves])


def _gini(positives, total):
    p = positives / np.maximum(total, 1)
    return 2 * p * (1 - p) * total


def _grow(x, y, names, rows, conditions, depth, min_leaf, leaves):
    labels = y[rows]
    best = None
    if depth > 0 and 0 < labels.sum() < labels.size:
        for j, name in enumerate(names):
            values = x[rows, j]
            order = np.argsort(values, kind="stable")
            sorted_values, sorted_labels = values[order], labels[order]
            cumulative = np.cumsum(sorted_labels)
            cuts = np.unique(np.linspace(min_leaf, rows.size - min_leaf, MAX_THRESHOLDS).astype(int))
            cuts = cuts[(cuts >= min_leaf) & (cuts <= rows.size - min_leaf)]
            cuts = cuts[sorted_values[cuts - 1] < sorted_values[np.minimum(cuts, rows.size - 1)]]
            if cuts.size == 0:
                continue
            left_pos = cumulative[cuts - 1]
            cost = _gini(left_pos, cuts) + _gini(labels.sum() - left_pos, rows.size - cuts)
            k = int(np.argmin(cost))
            if best is None or cost[k] < best[0]:
                threshold = 0.5 * (sorted_values[cuts[k] - 1] + sorted_values[cuts[k]])
                best = (cost[k], j, threshold)
    if best is None or best[0] >= _gini(labels.sum(), labels.size) - 1e-12:
        leaves.append((conditions, int(labels.size), int(labels.sum())))
        return
    _, j, threshold = best
    below = x[rows, j] < threshold
    _grow(x, y, names, rows[below], conditions + [f"{names[j]} < {threshold:.3g}"], depth - 1, min_leaf, leaves)
    _grow(x, y, names, rows[~below], conditions + [f"{names[j]} >= {threshold:.3g}"], depth - 1, min_leaf, leaves)
