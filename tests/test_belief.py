import numpy as np
import pytest

from models.belief import entropy, expected_information_gain, uniform_belief, update_belief


def test_update_matches_hand_computation():
    belief = np.array([0.5, 0.3, 0.2])
    posterior = np.array([0.2, 0.6, 0.2])
    expected = belief * posterior / np.sum(belief * posterior)
    assert np.allclose(update_belief(belief, posterior), expected)


def test_update_divides_by_the_training_prior():
    belief = uniform_belief(2)
    posterior = np.array([0.5, 0.5])
    prior = np.array([0.8, 0.2])  # the CNN saw class 0 four times as often
    assert np.allclose(update_belief(belief, posterior, prior), [0.2, 0.8])


def test_floor_keeps_every_class_alive_and_no_nan():
    belief = uniform_belief(3)
    for _ in range(50):
        belief = update_belief(belief, np.array([1.0, 0.0, 0.0]))
    assert np.all(belief > 0) and np.isfinite(belief).all()
    assert belief[0] > 0.999999
    recovered = belief
    for _ in range(5):
        recovered = update_belief(recovered, np.array([0.0, 1.0, 0.0]))
    assert recovered[1] > recovered[2]


def test_extreme_inputs():
    belief = uniform_belief(3)
    assert np.allclose(update_belief(belief, np.zeros(3)), belief)  # all-zero: uninformative
    assert np.allclose(update_belief(belief, np.ones(3)), belief)
    with pytest.raises(ValueError, match="NaN"):
        update_belief(belief, np.array([0.5, np.nan, 0.5]))
    with pytest.raises(ValueError, match="negative"):
        update_belief(belief, np.array([0.5, -0.1, 0.6]))
    with pytest.raises(ValueError, match="shape"):
        update_belief(belief, np.array([0.5, 0.5]))
    with pytest.raises(ValueError, match="class_prior"):
        update_belief(belief, np.array([0.5, 0.2, 0.3]), np.array([0.5, 0.5, 0.0]))
    with pytest.raises(ValueError, match="NaN"):
        update_belief(np.array([np.nan, 0.5, 0.5]), np.array([0.5, 0.2, 0.3]))


def test_entropy_and_information_gain():
    assert entropy(uniform_belief(4)) == pytest.approx(np.log(4))
    assert entropy(np.array([1.0, 0.0])) == 0.0
    belief = uniform_belief(3)
    assert expected_information_gain(belief, np.eye(3)) == pytest.approx(np.log(3))
    assert expected_information_gain(belief, np.full((3, 3), 1 / 3)) == pytest.approx(0.0, abs=1e-12)
    # Hand-computed binary symmetric channel with error 0.1 at a uniform prior: ln2 - H(0.1).
    bsc = np.array([[0.9, 0.1], [0.1, 0.9]])
    h = -(0.9 * np.log(0.9) + 0.1 * np.log(0.1))
    assert expected_information_gain(uniform_belief(2), bsc) == pytest.approx(np.log(2) - h)
    assert expected_information_gain(np.array([1.0, 0.0]), bsc) == pytest.approx(0.0, abs=1e-12)
