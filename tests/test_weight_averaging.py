"""`CNNTrainConfig.weight_average_decay`: the fit validates and returns the moving average of the
weights, not the last raw weights."""

import numpy as np
import pytest
import torch

from models.cnn import CNNConfig, SonarCNN
from models.cnn_train_config import CNNTrainConfig
from models.preprocess import INPUT_SIZE
from models.splits import crossfit_member, sector_partition
from models.train_cnn import FrameSet, fit


def _squares(per_class: int = 24) -> FrameSet:
    """Two classes: a small or a large bright square on noise."""
    rng = np.random.default_rng(0)
    images, labels = [], []
    for label, side in enumerate((8, 20)):
        for _ in range(per_class):
            image = rng.integers(0, 60, (40, 40)).astype(np.uint8)
            image[20 - side // 2:20 + side // 2, 20 - side // 2:20 + side // 2] = 200
            images.append(image)
            labels.append(label)
    azimuth = np.tile(np.arange(per_class) * 360.0 / per_class, 2)
    return FrameSet(images, np.array(labels), azimuth, np.repeat([0, 1], per_class), sector_partition(azimuth),
                    crossfit_member(azimuth))


def _distance_to_init(decay: float) -> float:
    """Largest absolute difference between the returned weights and the initial ones."""
    frames = _squares()
    config = CNNTrainConfig(width=4, batch_size=8, threads=1, max_epochs=3, weight_average_decay=decay)
    result = fit(frames, np.arange(len(frames.labels)), None, 2, config, seed=3, epochs=3)
    torch.manual_seed(3)  # fit seeds torch before it builds its model: the same initial weights
    initial = SonarCNN(CNNConfig(2, config.width, config.dropout, INPUT_SIZE)).state_dict()
    return max(float((result.model.state_dict()[name].float() - value.float()).abs().max())
               for name, value in initial.items() if value.is_floating_point())


def test_a_slow_average_stays_at_the_first_step_and_raw_weights_move_on():
    raw = _distance_to_init(0.0)
    # decay 1 - 1e-9: the average is the weights after the first step (a small warm-up step)
    averaged = _distance_to_init(1.0 - 1e-9)
    assert raw > 0.05
    assert averaged < raw / 5


@pytest.mark.parametrize("decay", [-0.1, 1.0, float("nan")])
def test_a_decay_outside_zero_to_one_is_refused(decay):
    with pytest.raises(ValueError, match="weight_average_decay"):
        CNNTrainConfig(weight_average_decay=decay)
