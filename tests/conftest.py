import signal

import numpy as np
import pytest

from dahl_gym.params import ArmParams, DahlParams, PlantParams

# A suite started as a background job of a shell without job control (a CI runner, `cmd &`
# in a script) inherits SIGINT ignored (POSIX), and so would every process a test starts: the
# Ctrl-C tests, which send SIGINT as a terminal does, would then test nothing. Restore the
# default here, so that children start with SIGINT at its default as under a terminal.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.fixture
def paper_plant() -> PlantParams:
    return PlantParams()


@pytest.fixture
def q_grid() -> np.ndarray:
    """(n, 2) grid of joint angles over a full turn of each joint, rad."""
    g = np.linspace(-np.pi, np.pi, 13)
    return np.stack(np.meshgrid(g, g), axis=-1).reshape(-1, 2)


@pytest.fixture
def frictionless() -> PlantParams:
    """The arm with friction effectively removed (sigma0 -> tiny, fv = 0)."""
    return PlantParams(
        friction=DahlParams(sigma0=(1e-12, 1e-12), coulomb=(1.0, 1.0), viscous=(0.0, 0.0))
    )


@pytest.fixture
def bench_arm() -> ArmParams:
    """Decoupled joints, no gravity: each joint a motor on the bench."""
    return ArmParams(coupling=0.0, gravity=0.0)
