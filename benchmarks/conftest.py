"""Fixtures shared by the benchmarks (the tests have their own in ``tests/conftest.py``)."""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest


@pytest.fixture(scope="session")
def arm():
    from sharedgrasp.kinematics.model import ArmModel

    return ArmModel()
