"""fino_sim.metrics against scikit-learn (installed for the tests only) and hand-worked cases."""
import numpy as np
import pytest

from fino_sim.metrics import auroc, classification_metrics, majority_baseline, metrics_report


def _check_against_sklearn(sklearn_metrics, seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 60))
    y = rng.integers(0, 2, n)
    s = np.round(rng.random(n), 1)          # rounded: ties in the scores exercise the AUROC tie rule
    pred = (s >= 0.5).astype(int)
    m = classification_metrics(y, s)
    p, r, f, _ = sklearn_metrics.precision_recall_fscore_support(y, pred, average="weighted", zero_division=0)
    acc = sklearn_metrics.accuracy_score(y, pred)
    assert m["precision"] == pytest.approx(p) and m["recall"] == pytest.approx(r)
    assert m["f1"] == pytest.approx(f) and m["accuracy"] == pytest.approx(acc)
    assert m["n"] == n
    assert m["confusion"] == sklearn_metrics.confusion_matrix(y, pred, labels=[0, 1]).tolist()
    if len(set(y.tolist())) == 2:
        assert m["auroc"] == pytest.approx(sklearn_metrics.roc_auc_score(y, s))
    else:
        assert m["auroc"] is None


def test_weighted_scores_match_sklearn():
    """Twelve random cases (2-59 episodes, tied scores, sometimes one class only) against scikit-learn.

    One test rather than one per case: scikit-learn takes about 2 s to import, and pytest-xdist would deal the
    cases out to every worker, each importing it. scikit-learn comes with librosa, so it is always there.
    """
    import sklearn.metrics as sklearn_metrics

    for seed in range(12):
        try:
            _check_against_sklearn(sklearn_metrics, seed)
        except AssertionError as e:
            raise AssertionError(f"case seed={seed}: {e}") from e


def test_hand_worked_case():
    # 3 failures, 1 success; predicted: fail, fail, success | success
    y = [1, 1, 1, 0]
    s = [0.9, 0.6, 0.2, 0.1]
    m = classification_metrics(y, s)
    assert m["confusion"] == [[1, 0], [1, 2]]
    # class 1: p=1, r=2/3, f=0.8 (weight 3/4); class 0: p=1/2, r=1, f=2/3 (weight 1/4)
    assert m["f1"] == pytest.approx(0.75 * 0.8 + 0.25 * 2 / 3)
    assert m["precision"] == pytest.approx(0.75 + 0.125)
    assert m["recall"] == pytest.approx(0.75) == m["accuracy"]
    assert m["auroc"] == pytest.approx(1.0)
    assert classification_metrics(y, s, threshold=0.15)["confusion"] == [[1, 0], [0, 3]]


def test_majority_baseline():
    y = np.array([1, 1, 1, 0, 0])
    b = majority_baseline(y)
    # all predicted 1: class 1 has precision 3/5, recall 1, F1 0.75; class 0 scores 0 (no prediction);
    # weighted by support 3:2, precision 0.6 * 0.6, recall 0.6, F1 0.6 * 0.75
    assert (b["precision"], b["recall"], b["f1"], b["accuracy"]) == pytest.approx((0.36, 0.6, 0.45, 0.6))
    assert b["confusion"] == [[0, 2], [0, 3]] and b["auroc"] == 0.5
    assert majority_baseline([0, 1])["confusion"] == [[1, 0], [1, 0]]    # a tie predicts success
    assert majority_baseline([1, 1])["auroc"] is None


def test_report_per_task_and_baselines():
    y = [1, 0, 1, 1, 0, 0]
    s = [0.8, 0.3, 0.4, 0.9, 0.1, 0.7]
    tasks = ["place", "place", "place", "put_on", "put_on", "put_on"]
    rep = metrics_report(y, s, tasks)
    assert rep["overall"]["n"] == 6 and set(rep["per_task"]) == {"place", "put_on"}
    assert rep["per_task"]["place"]["confusion"] == [[1, 0], [1, 1]]
    assert rep["per_task"]["place"]["majority"]["confusion"] == [[0, 1], [0, 2]]    # place's majority: failure
    assert rep["per_task"]["put_on"]["majority"]["confusion"] == [[2, 0], [1, 0]]   # put_on's: success
    assert rep["overall"]["majority"]["n"] == 6
    assert metrics_report(y, s)["per_task"] == {}


@pytest.mark.parametrize("y, s, match", [
    ([], [], "empty"),
    ([0, 2], [0.1, 0.2], "labels 0"),
    ([0, 1], [0.1], "shape"),
    ([0, 1], [0.1, float("nan")], "NaN"),
    ([[0, 1]], [[0.1, 0.2]], "one-dimensional"),
])
def test_bad_input_is_named(y, s, match):
    with pytest.raises(ValueError, match=match):
        classification_metrics(y, s)


def test_auroc_ties_count_half():
    assert auroc([0, 1], [0.5, 0.5]) == 0.5
    assert auroc([0, 0, 1], [0.2, 0.5, 0.5]) == pytest.approx(0.75)
