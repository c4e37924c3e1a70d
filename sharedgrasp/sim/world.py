"""The physics world: one pybullet client, its gravity and its time step.

Every pybullet call in ``sharedgrasp.sim`` passes ``physicsClientId=world.client``; nothing
connects at import time and no module keeps global pybullet state, so several worlds can live
in one process (e.g. one per worker).

Time step. The control loop runs at 100 Hz (10 ms ticks). The physics step is 1/200 s: it
divides the tick exactly (2 sub-steps, so a tick never jitters between 2 and 3 steps as it
would at pybullet's default 1/240 s), with 100 solver iterations. Against 1/400 s it cuts the
cost of the default run by a third (measured 2.2x -> 3.5x real time); the friction grasps are
as good (``tests/test_sim.py``: each finger presses at its 50 N limit, the bottle is lifted,
carried and dropped in the box; the default run gives the same placements at seeds 0-4). At
50 iterations the solver stops short of the contact force (40-43 N of the 50 N), so 100 stay.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import pybullet as p

from sharedgrasp.errors import ConfigError, SimulationError

DEFAULT_TIME_STEP_S = 1.0 / 200.0
STANDARD_GRAVITY_MPS2 = 9.80665


@dataclass(frozen=True)
class WorldConfig:
    """Physics settings, loadable from TOML with :func:`sharedgrasp.config.from_dict`.

    Attributes
    ----------
    time_step_s : physics step [s]; 1/200 by default (2 sub-steps per 100 Hz control tick).
    gravity_mps2 : magnitude of gravity along -z [m/s^2].
    solver_iterations : constraint-solver iterations per step (pybullet's default is 50, which
        leaves a squeezing finger's contact force short of its motor limit).
    """

    time_step_s: float = DEFAULT_TIME_STEP_S
    gravity_mps2: float = STANDARD_GRAVITY_MPS2
    solver_iterations: int = 100

    def validate(self) -> None:
        if not 1e-5 <= self.time_step_s <= 0.02:
            raise ConfigError(f"time_step_s must be in [1e-5, 0.02] s, got {self.time_step_s}")
        if not 0.0 <= self.gravity_mps2 <= 100.0:
            raise ConfigError(f"gravity_mps2 must be in [0, 100] m/s^2, got {self.gravity_mps2}")
        if not 1 <= self.solver_iterations <= 10_000:
            raise ConfigError(f"solver_iterations must be in [1, 10000], got {self.solver_iterations}")


class World:
    """One pybullet physics client (headless ``DIRECT`` by default, ``GUI`` on request).

    Use as a context manager, or call :meth:`close`::

        with World() as world:
            robot = Robot(world)
            world.step_for(0.01)

    Parameters
    ----------
    config : physics settings; :class:`WorldConfig` defaults if omitted.
    gui : open the pybullet GUI instead of the headless client.
    """

    def __init__(self, config: WorldConfig | None = None, *, gui: bool = False):
        self.config = config or WorldConfig()
        self.config.validate()
        self.gui = gui
        self.client: int = p.connect(p.GUI if gui else p.DIRECT)
        if self.client < 0:
            raise SimulationError("cannot connect to pybullet" + (" (GUI needs a display)" if gui else ""))
        self.time_step_s = self.config.time_step_s
        p.setGravity(0.0, 0.0, -self.config.gravity_mps2, physicsClientId=self.client)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.time_step_s,
            numSolverIterations=self.config.solver_iterations,
            numSubSteps=0,
            deterministicOverlappingPairs=1,
            physicsClientId=self.client,
        )
        if gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 0, physicsClientId=self.client)
        self._steps = 0
        self._owed_s = 0.0  # simulated time requested by step_for but not yet stepped [s]

    # -- lifetime -------------------------------------------------------------------------
    @property
    def is_connected(self) -> bool:
        return self.client >= 0 and bool(p.isConnected(physicsClientId=self.client))

    def _check(self) -> None:
        if not self.is_connected:
            raise SimulationError("the world is closed; create a new World")

    def close(self) -> None:
        """Disconnect the client; safe to call twice."""
        if self.client >= 0 and p.isConnected(physicsClientId=self.client):
            p.disconnect(physicsClientId=self.client)
        self.client = -1

    def __enter__(self) -> World:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:  # best effort: never leak a physics server
        try:
            self.close()
        except Exception:
            pass

    # -- time -----------------------------------------------------------------------------
    @property
    def time_s(self) -> float:
        """Simulated time since the world was created [s]."""
        return self._steps * self.time_step_s

    @property
    def steps(self) -> int:
        return self._steps

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` fixed steps."""
        self._check()
        if n < 0:
            raise SimulationError(f"step count must be >= 0, got {n}")
        for _ in range(n):
            p.stepSimulation(physicsClientId=self.client)
        self._steps += n

    def step_for(self, duration_s: float) -> int:
        """Advance by ``duration_s`` [s] of simulated time; returns the number of steps taken.

        Durations that are not a multiple of the step are carried over to the next call, so a
        100 Hz loop calling ``step_for(0.01)`` keeps exact time on average at any step size.
        """
        if not math.isfinite(duration_s) or duration_s < 0.0:
            raise SimulationError(f"duration must be a finite number >= 0 s, got {duration_s}")
        self._owed_s += duration_s
        n = math.floor(self._owed_s / self.time_step_s + 1e-9)
        self._owed_s -= n * self.time_step_s
        self.step(n)
        return n

    def __repr__(self) -> str:
        mode = "GUI" if self.gui else "DIRECT"
        return f"World(client={self.client}, {mode}, dt={self.time_step_s:.6g} s, t={self.time_s:.3f} s)"
