"""Null-space IK (eq. 5-7) against the obvious alternatives, in the same run.

- Per control tick: one ``NullSpaceIK.step`` (with ``dt`` = 10 ms) against one iteration of a
  plain damped-least-squares loop (same pose error, no null space, limits by clipping).
- Full solve from q_prefer on seeded reachable targets in the front workspace: ``solve``
  against the same plain DLS loop and against Pinocchio's CLIK example loop (error
  log6 in the end-effector frame, Jlog6, step 0.1, damping 1e-12), with joint clipping.
  Success rates go into ``extra_info`` and are printed.

Run: ``python -m pytest benchmarks/bench_ik.py --benchmark-only -s``
"""

from __future__ import annotations

import logging
import math

import numpy as np
import pinocchio as pin
import pytest

from sharedgrasp.kinematics.ik import NullSpaceIK
from sharedgrasp.kinematics.model import ArmModel

DT_S = 0.01  # the 100 Hz control period
N_SOLVE_TARGETS = 100
TICK_ROUNDS = 5000
POS_TOL_M = 1e-3
ROT_TOL_RAD = math.radians(0.5)


@pytest.fixture(scope="module")
def ik(arm):
    logging.getLogger("sharedgrasp.kinematics.ik").setLevel(logging.ERROR)
    return NullSpaceIK(arm)


@pytest.fixture(scope="module")
def targets(arm):
    """Seeded reachable targets where teleoperation happens: the heatmap box, facing forward."""
    rng = np.random.default_rng(99)
    out = []
    while len(out) < N_SOLVE_TARGETS:
        T = arm.fk(arm.random_q(rng))
        p = T[:3, 3]
        if 0.4 <= p[0] <= 0.9 and -0.7 <= p[1] <= 0.3 and 0.5 <= p[2] <= 0.8 and T[0, 0] > 0.5:
            out.append(T)
    return out


class PlainDls:
    """One Gauss-Newton step with damped least squares, no null space, joints clipped to limits."""

    def __init__(self, arm: ArmModel, damping: float = 0.02, max_step_rad: float = 0.2):
        self.model, self.data, self.fid = arm.model, arm.model.createData(), arm.ee_frame_id
        self.lower, self.upper = arm.limits.lower, arm.limits.upper
        self.lam2_eye = damping**2 * np.eye(6)
        self.max_step_rad = max_step_rad
        self.v_max = np.asarray(arm.model.velocityLimit)

    def error_and_jacobian(self, q, T):
        J = pin.computeFrameJacobian(self.model, self.data, q, self.fid, pin.LOCAL_WORLD_ALIGNED)
        oMf = self.data.oMf[self.fid]
        e = np.concatenate([T[:3, 3] - oMf.translation, pin.log3(T[:3, :3] @ oMf.rotation.T)])
        return e, J

    def advance(self, q, e, J, bound):
        dq = J.T @ np.linalg.solve(J @ J.T + self.lam2_eye, e)
        ratio = float(np.max(np.abs(dq) / bound))
        if ratio > 1.0:
            dq /= ratio
        return np.clip(q + dq, self.lower, self.upper)

    def step(self, q, T, dt=None):
        bound = self.max_step_rad if dt is None else np.minimum(self.max_step_rad, self.v_max * dt)
        e, J = self.error_and_jacobian(q, T)
        return self.advance(q, e, J, bound)

    def solve(self, T, q, max_iters=300):
        for _ in range(max_iters):
            e, J = self.error_and_jacobian(q, T)
            if np.linalg.norm(e[:3]) <= POS_TOL_M and np.linalg.norm(e[3:]) <= ROT_TOL_RAD:
                return True, q
            q = self.advance(q, e, J, self.max_step_rad)
        return False, q


def pinocchio_clik(arm: ArmModel, T, q, max_iters=1000, step=1e-1, damp=1e-12):
    """Pinocchio's inverse-kinematics (CLIK) example loop, on the end-effector frame, joints clipped."""
    model, data, fid = arm.model, arm.model.createData(), arm.ee_frame_id
    oMdes = pin.SE3(T[:3, :3], T[:3, 3])
    for _ in range(max_iters):
        pin.framesForwardKinematics(model, data, q)
        iMd = data.oMf[fid].actInv(oMdes)
        err = pin.log(iMd).vector  # in the end-effector frame
        if np.linalg.norm(iMd.translation) <= POS_TOL_M and np.linalg.norm(err[3:]) <= ROT_TOL_RAD:
            return True, q
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL)
        J = -pin.Jlog6(iMd.inverse()) @ J
        v = -J.T @ np.linalg.solve(J @ J.T + damp * np.eye(6), err)
        q = np.clip(pin.integrate(model, q, v * step), arm.limits.lower, arm.limits.upper)
    return False, q


def _tick_case(arm):
    """A teleoperation tick: the arm near q_prefer, the desired pose 5 mm and 1 deg away."""
    q = arm.q_prefer + 0.01
    T = arm.fk(arm.q_prefer)
    T[:3, 3] += (0.003, -0.004, 0.0)
    T[:3, :3] = pin.exp3(np.array([0.0, 0.0, math.radians(1.0)])) @ T[:3, :3]
    return q, T


def _report_tick(benchmark, name):
    data = np.asarray(benchmark.stats.stats.data) * 1e6
    median, p99 = float(np.median(data)), float(np.percentile(data, 99))
    benchmark.extra_info.update(median_us=median, p99_us=p99)
    print(f"\n{name}: median {median:.1f} us, p99 {p99:.1f} us per tick ({len(data)} ticks)")


@pytest.mark.benchmark(group="ik-tick")
def test_tick_null_space_step(benchmark, arm, ik):
    q, T = _tick_case(arm)
    benchmark.pedantic(ik.step, args=(q, T), kwargs={"dt": DT_S}, rounds=TICK_ROUNDS, iterations=1)
    _report_tick(benchmark, "NullSpaceIK.step")


@pytest.mark.benchmark(group="ik-tick")
def test_tick_plain_dls_step(benchmark, arm):
    q, T = _tick_case(arm)
    dls = PlainDls(arm)
    benchmark.pedantic(dls.step, args=(q, T), kwargs={"dt": DT_S}, rounds=TICK_ROUNDS, iterations=1)
    _report_tick(benchmark, "plain DLS step")


def _report_solve(benchmark, name, successes):
    rate = float(np.mean(successes))
    per_solve_ms = benchmark.stats.stats.median / N_SOLVE_TARGETS * 1e3
    benchmark.extra_info.update(success_rate=rate, median_ms_per_solve=per_solve_ms)
    print(f"\n{name}: {100 * rate:.1f} % converged from q_prefer, {per_solve_ms:.2f} ms per solve")


@pytest.mark.benchmark(group="ik-solve")
def test_solve_null_space(benchmark, arm, ik, targets):
    def run():
        return [ik.solve(T, arm.q_prefer).converged for T in targets]

    successes = benchmark.pedantic(run, rounds=3, iterations=1)
    _report_solve(benchmark, "NullSpaceIK.solve", successes)


@pytest.mark.benchmark(group="ik-solve")
def test_solve_plain_dls(benchmark, arm, targets):
    dls = PlainDls(arm)

    def run():
        return [dls.solve(T, arm.q_prefer.copy())[0] for T in targets]

    successes = benchmark.pedantic(run, rounds=3, iterations=1)
    _report_solve(benchmark, "plain DLS loop", successes)


@pytest.mark.benchmark(group="ik-solve")
def test_solve_pinocchio_clik_example(benchmark, arm, targets):
    def run():
        return [pinocchio_clik(arm, T, arm.q_prefer.copy())[0] for T in targets]

    successes = benchmark.pedantic(run, rounds=1, iterations=1)
    _report_solve(benchmark, "Pinocchio CLIK example loop", successes)
