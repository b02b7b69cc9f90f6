"""Object names have one source: the simulator's catalogue holds exactly the dataset's objects."""

from models.turntable import MATERIAL, OBJECT_CLASS, OBJECTS
from sim.catalogue import DEBRIS_NAMES


def test_sim_catalogue_matches_the_dataset_objects():
    assert sorted(DEBRIS_NAMES) == sorted(OBJECTS)


def test_every_grouping_names_every_object():
    assert set(OBJECT_CLASS) == set(MATERIAL) == set(OBJECTS)
