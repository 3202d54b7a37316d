"""Simulations shared by the simulation tests (built once per session; `sim_run` is in test/conftest.py)."""
import pytest


@pytest.fixture(scope='session')
def simulations():
    """(lighting, height) -> Simulation of seed 5, 20 frames, for the three lightings and both heights."""
    from place_recognition.simulation import Simulation
    return {(light, h): Simulation(light, h, 5, 20) for light in ('cloudy', 'sunny', 'night') for h in (0.98, 0.36)}
