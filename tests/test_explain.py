"""The failure rule: a shallow tree over scenario features, read as one sentence."""

import numpy as np
import pytest

from reachsafe.errors import ReachsafeError
from reachsafe.explain import decision_rule


def test_recovers_a_planted_rule():
    rng = np.random.default_rng(0)
    features = {"theta0": rng.uniform(-0.8, 0.8, 2000), "x0": rng.uniform(-0.2, 0.2, 2000),
                "noise": rng.uniform(0, 1, 2000)}
    labels = (features["theta0"] > 0.4) | ((features["theta0"] < -0.5) & (features["x0"] > 0.0))
    rule = decision_rule(features, labels, depth=3)
    assert rule.accuracy > 0.99 and rule.baseline_accuracy < rule.accuracy
    assert "theta0 >= 0.4" in rule.sentence and "noise" not in rule.sentence
    assert sum(n for _, n, _ in rule.leaves) == 2000 and sum(v for _, _, v in rule.leaves) == int(labels.sum())


def test_no_violations_and_bad_shapes():
    rule = decision_rule({"a": np.arange(50.0)}, np.zeros(50, dtype=bool))
    assert rule.accuracy == 1.0 and "no region" in rule.sentence
    with pytest.raises(ReachsafeError, match="feature rows"):
        decision_rule({"a": np.arange(5.0)}, np.zeros(4, dtype=bool))
