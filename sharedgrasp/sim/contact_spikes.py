"""Contact spikes: a physics step that resolves a contact with a sudden impulse (a fault).

A physics engine that finds two bodies interpenetrating pushes them apart within one step; after
a deep penetration (a fast finger, a stacking error, a solver that did not converge) the push is
a spike, and the object leaves with a speed it never had. :class:`ContactSpikes` injects such
spikes into a run (``faults.contact_spike_rate_hz`` and ``faults.contact_spike_speed_m_s`` of
:class:`~sharedgrasp.teleop.faults.FaultConfig`): at Poisson-distributed times one object of the
scene, chosen at random, gets ``contact_spike_speed_m_s`` added to its velocity in a random
direction of the upper half-space (a contact pushes an object off what it stands on or is held
by, not into it). Everything is seeded by the run's seed.
"""

from __future__ import annotations

import numpy as np
import pybullet as p

from sharedgrasp.errors import ConfigError


class ContactSpikes:
    """Kicks the scene's objects at random as ``config`` says (seeded by ``seed``)."""

    def __init__(self, scene, config, seed: int):
        config.validate()
        if not config.physics_faults:
            raise ConfigError(
                "ContactSpikes needs faults.contact_spike_rate_hz and contact_spike_speed_m_s > 0"
            )
        self.scene = scene
        self.rate_hz = float(config.contact_spike_rate_hz)
        self.speed_m_s = float(config.contact_spike_speed_m_s)
        self._rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xC0A7]))
        self._next_s = self._rng.exponential(1.0 / self.rate_hz)
        self.spikes: list[tuple[float, str]] = []  # (t [s], object id) of every spike

    def before_step(self, t_s: float, dt_s: float) -> None:
        """Apply the spikes whose time falls in the physics step from ``t_s`` to ``t_s + dt_s``."""
        while self._next_s < t_s + dt_s:
            ids = sorted(self.scene.objects)
            if ids:
                self._kick(t_s, ids[int(self._rng.integers(len(ids)))])
            self._next_s += self._rng.exponential(1.0 / self.rate_hz)

    def _kick(self, t_s: float, object_id: str) -> None:
        direction = self._rng.standard_normal(3)
        direction[2] = abs(direction[2])
        direction /= max(float(np.linalg.norm(direction)), 1e-12)
        body, client = self.scene.objects[object_id].body_id, self.scene.client
        v, w = p.getBaseVelocity(body, physicsClientId=client)
        p.resetBaseVelocity(body, list(np.asarray(v) + self.speed_m_s * direction), w, physicsClientId=client)
        self.spikes.append((round(float(t_s), 4), object_id))

    def summary(self) -> dict:
        return {"spikes": len(self.spikes), "at": [{"t_s": t, "object": o} for t, o in self.spikes]}
