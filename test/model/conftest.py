"""Shared fixtures of the model tests: the nominal plant and its trim point."""
import pytest

from rfgun_ros.model import GunPlant, load_nominal, trim


@pytest.fixture(scope="module")
def plant():
    return GunPlant(load_nominal())


@pytest.fixture(scope="module")
def op(plant):
    return trim(plant)
