"""Measures of recorded motion shared by the run summary and the study metrics."""

from __future__ import annotations

import numpy as np
from scipy.signal import butter, sosfiltfilt

from sharedgrasp.errors import InputError

# Voluntary arm movement has its power below about 5 Hz; physiological tremor sits at 8-12 Hz
# (Elble, 2003) and tracker noise is white. Path lengths are measured on the hand trajectory
# low-passed at this cutoff, so they count the movement, not the noise (which at 90 Hz and
# 0.5 mm per axis would add metres over a trial).
HAND_PATH_CUTOFF_HZ = 5.0


def path_length_m(p: np.ndarray) -> float:
    """Length of a polyline ``p`` shape (N, 3) [m], over finite consecutive points."""
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"positions must be (N, 3), got {p.shape}")
    if len(p) < 2:
        return 0.0
    steps = np.linalg.norm(np.diff(p, axis=0), axis=1)
    return float(steps[np.isfinite(steps)].sum())


def lowpass(p: np.ndarray, rate_hz: float, cutoff_hz: float = HAND_PATH_CUTOFF_HZ) -> np.ndarray:
    """Zero-phase 2nd-order Butterworth low-pass of ``p`` (N, d) sampled at ``rate_hz``."""
    p = np.asarray(p, dtype=float)
    if not 0 < cutoff_hz < rate_hz / 2:
        raise InputError(f"cutoff {cutoff_hz} Hz must be in (0, {rate_hz / 2}) for a {rate_hz} Hz signal")
    if len(p) < 16:  # too short to filter: the raw samples are the best estimate
        return p.copy()
    sos = butter(2, cutoff_hz, fs=rate_hz, output="sos")
    return sosfiltfilt(sos, p, axis=0)


def hand_path_m(p: np.ndarray, rate_hz: float) -> float:
    """The hand's linear trajectory length [m]: path of the low-passed positions."""
    return path_length_m(lowpass(p, rate_hz))


class DisturbanceMonitor:
    """Objects moved by something other than the grasp that carries them.

    Fed the objects' poses at a fixed rate with, per object, whether it is being handled (held,
    lifted, carried, released into the box, or put back by the experimenter); every other
    displacement of more than ``move_m`` or tilt of more than ``tilt_deg`` from where the object
    last rested is recorded once, with who had authority then: the robot (its automatic motion,
    or the blend with the robot's share above one half) or the operator. The object's rest pose is
    then taken again once it has come to rest.
    """

    def __init__(self, move_m: float = 0.01, tilt_deg: float = 5.0):
        self.move_m, self.tilt_deg = move_m, tilt_deg
        self._rest: dict[str, np.ndarray] = {}
        self._moving: dict[str, dict] = {}
        self.events: list[dict] = []

    def update(self, t_s: float, poses: dict[str, np.ndarray], handled: set[str], robot_in_control: bool):
        for name, T in poses.items():
            if name in handled or name not in self._rest:
                self._rest[name] = T.copy()
                self._moving.pop(name, None)
                continue
            rest = self._rest[name]
            moved = float(np.linalg.norm(T[:2, 3] - rest[:2, 3]))
            cos = float(np.clip(T[:3, 2] @ rest[:3, 2], -1.0, 1.0))
            tilt = float(np.degrees(np.arccos(cos)))
            event = self._moving.get(name)
            if event is None and (moved > self.move_m or tilt > self.tilt_deg):
                event = {
                    "object": name,
                    "t_s": round(t_s, 2),
                    "by": "robot" if robot_in_control else "operator",
                }
                self._moving[name] = event
                self.events.append(event)
            if event is not None:
                event["moved_m"] = round(max(moved, event.get("moved_m", 0.0)), 4)
                event["tilt_deg"] = round(max(tilt, event.get("tilt_deg", 0.0)), 1)


# -- following the command --------------------------------------------------------------------
FOLLOW_TOLERANCE_M = 0.01
FOLLOW_TOLERANCE_DEG = 5.0
FOLLOW_DELAY_S = 0.3  # the arm may take this long to come within the tolerance of a command
REACH_SAMPLES = 32  # random IK starts per pose when deciding whether a command is reachable
REACH_STRIDE_S = 0.05  # reachability is decided every this often among the off-tolerance ticks
_QUANTILES = {"p50": np.median, "p95": lambda x: np.percentile(x, 95), "max": np.max}


def poses_from_columns(traj, prefix: str) -> np.ndarray:
    """(N, 4, 4) poses from a trajectory log's ``{prefix}_{x,y,z}_m`` and ``{prefix}_q{x,y,z,w}``."""
    from scipy.spatial.transform import Rotation

    p = np.column_stack([traj.column(f"{prefix}_{a}_m") for a in "xyz"])
    q = np.column_stack([traj.column(f"{prefix}_q{a}") for a in "xyzw"])
    T = np.repeat(np.eye(4)[None], len(p), axis=0)
    T[:, :3, :3] = Rotation.from_quat(q).as_matrix()
    T[:, :3, 3] = p
    return T


def reachable(
    chain, T_base_ee: np.ndarray, *, samples: int = REACH_SAMPLES, seed: int = 0, collision_free=None
) -> np.ndarray:
    """Whether each pose (N, 4, 4) has an IK solution inside the joint limits, from ``samples``
    seeded random starts (batched C++ IK; a pose it misses from every start counts as out of reach).
    With ``collision_free(q) -> bool`` (or a sequence of them, one per pose), only solutions it
    accepts count.
    """
    T = np.asarray(T_base_ee, dtype=float).reshape(-1, 4, 4)
    if not len(T):
        return np.zeros(0, dtype=bool)
    rng = np.random.default_rng(seed)
    lo, hi = chain.lower, chain.upper
    starts = rng.uniform(lo, hi, (len(T) * samples, len(lo)))
    r = chain.ik(np.repeat(T, samples, axis=0), starts, restarts=0, max_iters=200)
    ok = r.success.reshape(len(T), samples).copy()
    return _collision_free(ok, r.q.reshape(len(T), samples, -1), collision_free).any(axis=1)


def _collision_free(ok: np.ndarray, q: np.ndarray, collision_free) -> np.ndarray:
    """``ok`` (N, S), the solutions ``q`` (N, S, 7) of N poses that count, with those that
    ``collision_free`` rejects taken out: one check ``(q) -> bool`` for every pose, or a sequence
    of them, one per pose (None: every solution counts)."""
    if collision_free is None:
        return ok
    checks = [collision_free] * len(ok) if callable(collision_free) else list(collision_free)
    if len(checks) != len(ok):
        raise InputError(f"collision_free: one check per pose expected ({len(ok)}), got {len(checks)}")
    for i, j in zip(*np.nonzero(ok), strict=True):
        ok[i, j] = bool(checks[i](q[i, j]))
    return ok


def attainable(
    chain,
    T_base_ee: np.ndarray,
    q_from: np.ndarray,
    max_change_rad: np.ndarray,
    *,
    samples: int = REACH_SAMPLES,
    seed: int = 0,
    collision_free=None,
) -> np.ndarray:
    """Whether each pose (N, 4, 4) has an IK solution inside the joint limits whose change from
    ``q_from`` (N, 7) is at most ``max_change_rad`` (7,) on every joint: a solution the arm,
    starting at ``q_from``, could get to at its velocity limits within the time those changes
    take. Searched with the batched C++ IK from ``q_from`` and from ``samples`` seeded starts
    drawn inside that box (IK converges to a solution near its start, so a solution inside the
    box is found from a start inside it). With ``collision_free(q) -> bool`` (or a sequence of
    them, one per pose), only solutions it accepts count.
    """
    T = np.asarray(T_base_ee, dtype=float).reshape(-1, 4, 4)
    q0 = np.asarray(q_from, dtype=float).reshape(len(T), -1)
    if not len(T):
        return np.zeros(0, dtype=bool)
    step = np.asarray(max_change_rad, dtype=float)
    lo = np.maximum(q0 - step, chain.lower)
    hi = np.minimum(q0 + step, chain.upper)
    rng = np.random.default_rng(seed)
    starts = np.concatenate(
        [q0[:, None, :], rng.uniform(lo[:, None, :], hi[:, None, :], (len(T), samples, q0.shape[1]))], axis=1
    )
    r = chain.ik(
        np.repeat(T, samples + 1, axis=0), starts.reshape(-1, q0.shape[1]), restarts=0, max_iters=200
    )
    q = r.q.reshape(len(T), samples + 1, -1)
    slack = 1e-6
    ok = r.success.reshape(len(T), samples + 1) & np.all(
        (q >= lo[:, None, :] - slack) & (q <= hi[:, None, :] + slack), axis=2
    )
    return _collision_free(ok, q, collision_free).any(axis=1)


def tracking_error(
    T_cmd,
    T_ee,
    states,
    chain,
    dt_s: float,
    *,
    seed: int = 0,
    collision_free=None,
    collision_free_at=None,
    q=None,
    velocity_limit=None,
) -> dict:
    """Per state, how well the end-effector followed its command.

    ``T_cmd``, ``T_ee`` (N, 4, 4) per tick, ``states`` (N,) the machine's state per tick. Gives the
    distributions of the position [m] and rotation [deg] errors (median, 95th percentile,
    maximum), the share of ticks within 1 cm and 5 degrees, and, over the ticks whose command the
    arm can reach at all (``reachable``, with ``collision_free(q)`` if given: reachable and
    collision-free, or with ``collision_free_at(tick) -> check`` the check of that tick (the
    scene changes during a run); decided every ``REACH_STRIDE_S`` among the ticks off the tolerance, a tick
    within it being reachable), the share within the tolerance and the share that is within it
    or has been off it for at most ``FOLLOW_DELAY_S`` (the arm following where it can, allowing
    it time to get there).

    With the measured joints ``q`` (N, 7) [rad] and the arm's ``velocity_limit`` (7,) [rad/s],
    also the share of those followed among the ticks whose command is *attainable*: a tick off
    the tolerance for longer than ``FOLLOW_DELAY_S`` counts only if an IK solution of its
    command (collision-free with ``collision_free``) was within ``FOLLOW_DELAY_S`` of joint
    travel at the velocity limits from where the arm was ``FOLLOW_DELAY_S`` before (``attainable``);
    one that is not could be followed that fast by no controller of this arm: a wrist that
    must turn round, or another branch a large joint motion away.
    """
    states = np.asarray(states)
    e_p = np.linalg.norm(T_cmd[:, :3, 3] - T_ee[:, :3, 3], axis=1)
    R_rel = np.einsum("nji,njk->nik", T_ee[:, :3, :3], T_cmd[:, :3, :3])
    cos = np.clip((np.trace(R_rel, axis1=1, axis2=2) - 1.0) / 2.0, -1.0, 1.0)
    e_r = np.degrees(np.arccos(cos))
    within = (e_p <= FOLLOW_TOLERANCE_M) & (e_r <= FOLLOW_TOLERANCE_DEG)
    stride = max(1, round(REACH_STRIDE_S / dt_s))

    def checks(ticks: np.ndarray):  # the collision check(s) for the commands of ``ticks``
        if collision_free_at is None:
            return collision_free
        return [collision_free_at(int(k)) for k in ticks]

    # Reachability of the commands off the tolerance, decided on a stride and held in between.
    can = _on_stride(
        ~within, stride, lambda probe: reachable(chain, T_cmd[probe], seed=seed, collision_free=checks(probe))
    )
    # For how many ticks each tick has been off the tolerance (0 when within).
    off_ticks = np.zeros(len(states), dtype=int)
    for k in range(len(states)):
        off_ticks[k] = 0 if within[k] else (off_ticks[k - 1] if k else 0) + 1
    delay = round(FOLLOW_DELAY_S / dt_s)
    followed = off_ticks <= delay
    reached = None
    if q is not None and velocity_limit is not None:
        reached = _attainable_ticks(
            chain,
            T_cmd,
            np.asarray(q, dtype=float),
            velocity_limit,
            ~followed & can,
            delay,
            stride,
            seed,
            checks,
        )
    out = {}
    for state in dict.fromkeys(states.tolist()):
        m = states == state
        mr = m & can
        out[state] = {
            "ticks": int(m.sum()),
            "position_m": {k: round(float(f(e_p[m])), 4) for k, f in _QUANTILES.items()},
            "rotation_deg": {k: round(float(f(e_r[m])), 2) for k, f in _QUANTILES.items()},
            "within_1cm_5deg": round(float(np.mean(within[m])), 4),
            "reachable": round(float(np.mean(can[m])), 4),
            "within_when_reachable": round(float(np.mean(within[mr])), 4) if mr.any() else None,
            "followed_within_0p3s": round(float(np.mean(followed[mr])), 4) if mr.any() else None,
        }
        if reached is not None:
            ma = mr & reached
            out[state]["attainable"] = round(float(np.mean(reached[mr])), 4) if mr.any() else None
            out[state]["followed_when_attainable"] = (
                round(float(np.mean(followed[ma])), 4) if ma.any() else None
            )
    return out


def _on_stride(asked: np.ndarray, stride: int, decide) -> np.ndarray:
    """Per tick, True where not ``asked``; for the asked ticks, ``decide(probe)`` (bool per probe)
    at the first asked tick of each window of ``stride`` ticks, held for the window's others."""
    out = np.ones(len(asked), dtype=bool)
    idx = np.flatnonzero(asked)
    if not len(idx):
        return out
    probe = idx[(idx // stride) != np.concatenate([[-1], idx[:-1] // stride])]  # first per window
    window = {int(k // stride): bool(v) for k, v in zip(probe, decide(probe), strict=True)}
    out[idx] = [window[int(k // stride)] for k in idx]
    return out


def _attainable_ticks(chain, T_cmd, q, velocity_limit, late, delay, stride, seed, checks) -> np.ndarray:
    """Per tick, whether its command is attainable (see ``tracking_error``); decided for the
    ``late`` ticks (off the tolerance for longer than ``delay`` ticks) on the stride of the
    reachability, every other tick counting as attainable. ``checks(ticks)`` gives the collision
    check(s) for those ticks' commands."""
    max_change_rad = np.asarray(velocity_limit, dtype=float)[: q.shape[1]] * FOLLOW_DELAY_S

    def decide(probe: np.ndarray) -> np.ndarray:
        q_from = q[np.maximum(probe - delay, 0)]
        return attainable(
            chain, T_cmd[probe], q_from, max_change_rad, seed=seed, collision_free=checks(probe)
        )

    return _on_stride(late, stride, decide)
