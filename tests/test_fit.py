"""The CNN fit (`models.train_cnn.fit`): `CNNTrainConfig.weight_average_decay` validates and returns
the moving average of the weights, not the last raw weights; `CNNTrainConfig.patience` stops a fit
after that many epochs without improvement, and None runs the whole schedule."""

import numpy as np
import pytest
import torch

from models import train_cnn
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


def _epochs_run(patience: int | None, monkeypatch) -> tuple[int, int]:
    """Epochs run and best epoch of a 6-epoch fit whose validation score never changes."""
    frames = _squares(per_class=8)
    monkeypatch.setattr(train_cnn, "predict_logits", lambda model, images: np.zeros((len(images), 2)))
    config = CNNTrainConfig(width=4, batch_size=8, threads=1, max_epochs=6, patience=patience)
    everything = np.arange(len(frames.labels))
    result = fit(frames, everything, everything, 2, config, seed=0)
    return len(result.history), result.best_epoch


def test_patience_stops_after_that_many_epochs_without_improvement(monkeypatch):
    assert _epochs_run(2, monkeypatch) == (3, 1)  # epoch 1 sets the best; 2 and 3 do not beat it


def test_no_patience_runs_the_whole_schedule_and_keeps_the_best_epoch(monkeypatch):
    assert _epochs_run(None, monkeypatch) == (6, 1)


@pytest.mark.parametrize("patience", [0, -3])
def test_a_patience_below_one_is_refused(patience):
    with pytest.raises(ValueError, match="patience"):
        CNNTrainConfig(patience=patience)


@pytest.mark.parametrize("folds", [0, 1, 3, 8])
def test_a_cross_fit_fold_count_the_split_does_not_define_is_refused(folds):
    with pytest.raises(ValueError, match="crossfit_folds"):
        CNNTrainConfig(crossfit_folds=folds)


@pytest.mark.parametrize("name", ["perturb_probability", "recrop_probability", "appearance_probability"])
@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_an_augmentation_share_outside_zero_to_one_is_refused(name, value):
    with pytest.raises(ValueError, match=name):
        CNNTrainConfig(**{name: value})


def test_the_appearance_augmentation_when_off_leaves_the_training_views_as_they_were():
    """Off (the real CNN's default), it draws nothing, so every other augmentation sees the same
    random stream: the views equal those of the chain without the term, computed here by hand."""
    from models import augment
    from models.preprocess import preprocess

    image = _squares().images[30]
    config = CNNTrainConfig()
    view = train_cnn._train_view(image, config, np.random.default_rng(7))
    rng = np.random.default_rng(7)
    crop = augment.recrop(image, rng, centred=False) if rng.random() < config.recrop_probability else image
    x = preprocess(crop)
    if rng.random() < 0.5:
        x = x[:, ::-1]
    x = x * rng.uniform(0.8, 1.25) + rng.normal(0.0, 0.05, x.shape)
    if rng.random() < config.perturb_probability:
        x = augment.perturb(x.astype(np.float32), rng)
    assert np.array_equal(view, x.astype(np.float32))
    on = train_cnn._train_view(image, CNNTrainConfig(appearance_probability=1.0), np.random.default_rng(7))
    assert not np.array_equal(on, view)
