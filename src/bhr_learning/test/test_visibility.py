"""The visibility model: cases computed by hand, the kernel density estimates of scikit-learn, the blocked
cross-validation, the file, and the frames of a bag whose markers were lost."""

from __future__ import annotations

import numpy as np
import pytest
from sklearn.neighbors import KernelDensity

from bhr_learning.stage2.visibility import (
    VisibilityData,
    VisibilityError,
    fit_hand_visibility,
    read_visibility,
    write_visibility,
)

JOINTS = ("r_shoulder_pitch", "l_shoulder_pitch", "r_elbow")


def data_of(poses, seen) -> VisibilityData:
    return VisibilityData(JOINTS[: np.shape(poses)[1]], ("red",), np.asarray(poses, float), np.asarray(seen)[:, None])


def test_one_frame_per_class_gives_the_logit_computed_by_hand():
    # Seen at 0, hidden at 1 (each joint in units of its explored range, here 1 rad): the logit at q is
    # (-(q - 1)^2 + q^2) / (2 h^2) = (2 q - 1) / (2 h^2).
    data = data_of([[0.0], [1.0]], [True, False])
    hand = fit_hand_visibility(data, "red", ["r_shoulder_pitch"], bandwidths=(0.1,), folds=2)
    q = np.array([[0.0], [0.5], [0.7], [1.2]])
    np.testing.assert_allclose(hand.hidden_logit(q, ["r_shoulder_pitch"]), (2 * q[:, 0] - 1) / (2 * 0.1**2))
    assert hand.hidden_probability(q, ["r_shoulder_pitch"])[1] == pytest.approx(0.5)
    # Joints are looked up by name: another column order gives the same answer.
    both = np.column_stack([np.zeros(4), q[:, 0]])
    np.testing.assert_allclose(
        hand.hidden_logit(both, ["l_shoulder_pitch", "r_shoulder_pitch"]), hand.hidden_logit(q, ["r_shoulder_pitch"])
    )
    with pytest.raises(VisibilityError, match="r_shoulder_pitch"):
        hand.hidden_logit(q, ["l_shoulder_pitch"])


def test_the_posterior_is_the_two_classes_kernel_densities_weighed_by_their_frames():
    rng = np.random.default_rng(3)
    poses = rng.uniform(-1.0, 1.0, (300, 3))
    seen = poses[:, 0] + 0.3 * rng.standard_normal(300) < 0.2
    data = VisibilityData(JOINTS, ("red",), poses, seen[:, None])
    hand = fit_hand_visibility(data, "red", list(JOINTS), bandwidths=(0.15,))
    query = rng.uniform(-1.0, 1.0, (50, 3))
    # scikit-learn's density of each class, in the model's units (each joint over its explored range)
    scale = np.ptp(poses, axis=0)
    width = 0.15
    density = {
        label: np.exp(KernelDensity(bandwidth=width).fit(poses[mask] / scale).score_samples(query / scale))
        for label, mask in (("hidden", ~seen), ("seen", seen))
    }
    hidden = (~seen).sum() * density["hidden"]
    expected = hidden / (hidden + seen.sum() * density["seen"])
    np.testing.assert_allclose(hand.hidden_probability(query, JOINTS), expected, rtol=1e-9, atol=1e-12)


def test_the_cross_validation_picks_a_bandwidth_that_beats_the_majority_rule():
    # A hand hidden whenever the elbow is past 0.3 rad, explored along a slow sweep (neighbouring frames alike).
    t = np.linspace(0.0, 12.0, 600)
    poses = np.column_stack([np.sin(t), np.sin(0.7 * t + 1.0), np.sin(1.3 * t)])
    seen = poses[:, 2] < 0.3
    hand = fit_hand_visibility(VisibilityData(JOINTS, ("red",), poses, seen[:, None]), "red", list(JOINTS))
    assert hand.cv["folds"] == 5 and set(hand.cv["log_loss"]) == {"0.02", "0.05", "0.1", "0.2", "0.3"}
    assert hand.cv["log_loss"][f"{hand.bandwidth:g}"] == min(hand.cv["log_loss"].values())
    assert hand.cv["accuracy"] > hand.cv["base_accuracy"] + 0.15, hand.cv
    summary = hand.summary()
    assert summary["frames"] == 600 and summary["hidden"] == int((~seen).sum()) and summary["joints"] == list(JOINTS)
    # Far past the last hidden frame the model keeps calling it hidden; far on the seen side, seen.
    far = np.array([[0.0, 0.0, 3.0], [0.0, 0.0, -3.0]])
    hidden_far, seen_far = hand.hidden_probability(far, JOINTS)
    assert hidden_far > 0.99 and seen_far < 0.01, (hidden_far, seen_far)


def test_a_hand_never_lost_is_never_hidden():
    data = data_of([[0.0], [0.5], [1.0]], [True, True, True])
    hand = fit_hand_visibility(data, "red", ["r_shoulder_pitch"], folds=3)
    assert hand.hidden_probability(np.array([[0.2], [5.0]]), ["r_shoulder_pitch"]).tolist() == [0.0, 0.0]


def test_bad_fits_name_what_is_wrong():
    data = data_of([[0.0], [1.0], [2.0]], [True, False, True])
    with pytest.raises(VisibilityError, match="green"):
        fit_hand_visibility(data, "green", ["r_shoulder_pitch"], folds=2)
    with pytest.raises(VisibilityError, match="tail"):
        fit_hand_visibility(data, "red", ["tail"], folds=2)
    with pytest.raises(VisibilityError, match="at least 5 frames"):
        fit_hand_visibility(data, "red", ["r_shoulder_pitch"])
    with pytest.raises(VisibilityError, match="non-finite"):
        data_of([[np.nan]], [True])


def test_the_file_reads_back_and_bad_files_are_named(tmp_path):
    data = VisibilityData(JOINTS, ("red", "green"), np.arange(12.0).reshape(4, 3) / 10, np.eye(4, 2, dtype=bool))
    path = write_visibility(data, tmp_path / "visibility.csv")
    back = read_visibility(path)
    assert back.joint_names == JOINTS and back.colours == ("red", "green")
    np.testing.assert_allclose(back.poses, data.poses)
    np.testing.assert_array_equal(back.seen, data.seen)
    assert back.counts() == {"frames": 4, "seen": {"red": 1, "green": 1}}
    bad = tmp_path / "bad.csv"
    for text, expected in (
        ("r_elbow,l_elbow\n0,1\n", "seen_<colour>"),
        ("r_elbow,seen_red\n0.1,0.5\n", "0 or 1"),
        ("r_elbow,seen_red\n0.1,x\n", "not a table of numbers"),
        ("r_elbow,seen_red\nnan,1\n", "non-finite"),
        ("seen_red,r_elbow\n1,0.1\n", "joint columns then"),
    ):
        bad.write_text(text)
        with pytest.raises(VisibilityError, match=expected) as caught:
            read_visibility(bad)
        assert str(bad) in str(caught.value)
    with pytest.raises(VisibilityError, match="cannot read"):
        read_visibility(tmp_path / "missing.csv")
