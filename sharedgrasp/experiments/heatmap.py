"""Workspace heat map of the best grasp's penalised manipulability, raw vs completed clouds (Fig. 6).

An object is moved over the paper's grid (x 0.4-0.9, y -0.7-0.3, z 0.5-0.8 m in the base frame);
at each position the best ``C = P M`` (eq. 10) over the object's grasps is computed twice: with
the grasps a single view of the head camera allows (raw) and with the grasps of the completed
cloud (compensated). The modelling choices, all written into ``heatmap.json``:

- Object position: the bottle's bottom centre, standing upright on a table top at that height
  (the paper does not say what supports the object; a table top that moves with the object is
  used). The table constrains the hand (candidates) and the arm (coal, at the IK solution).
- Camera: the head's Xtion at the fixed head angles of experiment 1's scene (``assets/scenes/
  single.toml``: the paper's "predefined angle", aimed at the bottle at x 0.74, y -0.07). The raw grasps at a position are
  those generated on the cloud the camera sees from there: the visible side turns with the
  azimuth of the camera-to-object ray, and the view elevation (binned) decides how much of the
  top is seen. Clouds come from a :class:`~sharedgrasp.grasping.coverage.CloudSource` (synthetic
  by default: the honest model of what the camera sees of a known bottle from each position;
  the perception pipeline's clouds plug in through the same protocol).
- Candidates are generated once per view elevation bin in the object frame (they are the same at
  every position up to that rotation) and reduced to representatives: the best-scored grasp per
  (approach azimuth, approach elevation, height) bin; the best C over the representatives is
  what is reported.
- IK rule (:class:`RowEvaluator`): the C-maximising search over self-motion restarts
  (``ArmChain.search``) at the start of each row and every ``research_every_m`` along it, the
  solutions continued from cell to cell in between (warm starts); candidates beyond the arm's
  reach sphere are not searched (early exit); the best reached solution whose arm links clear
  the table wins.
- Counting (DESIGN.md, "The heatmap's definitions"): the x-y area (a cell counts if any height
  passes the threshold) and the 3-D volume, both reported, with the distribution of best C.
"""

from __future__ import annotations

import hashlib
import io
import json
import math
import shutil
import time
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from sharedgrasp.config import ConfigError, to_dict, write_json_atomic
from sharedgrasp.errors import AssetError
from sharedgrasp.geometry import rot_z
from sharedgrasp.grasping.coverage import SyntheticBottle
from sharedgrasp.jobs import Backend, Job, LocalBackend, Task, run_jobs
from sharedgrasp.kinematics.chain import DEFAULT_PENALTY_K

CONDITIONS = ("raw", "compensated")


@dataclass
class SyntheticMesh(SyntheticBottle):
    """Synthetic clouds of any mesh object (as :class:`SyntheticBottle`, from the mesh surface):
    ``raw`` is the z-buffered view, ``completed`` the whole surface (an exact template match)."""

    mesh: object = None
    seed: int = 0

    @cached_property
    def _surface(self) -> tuple[np.ndarray, np.ndarray]:
        """Points about ``surface_step_m`` apart on the surface (seeded, area-weighted), with the
        triangles' outward normals; faces pointing down (the base) excluded."""
        v, t = self.mesh.vertices, self.mesh.triangles
        a, b, c = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
        cross = np.cross(b - a, c - a)
        area = 0.5 * np.linalg.norm(cross, axis=1)
        normal = cross / np.maximum(2 * area, 1e-18)[:, None]
        keep = normal[:, 2] > -0.99
        rng = np.random.default_rng(self.seed)
        n = int(np.ceil(area[keep].sum() / self.surface_step_m**2))
        face = rng.choice(np.flatnonzero(keep), size=n, p=area[keep] / area[keep].sum())
        r1, r2 = rng.random(n), rng.random(n)
        s1 = np.sqrt(r1)
        pts = (1 - s1)[:, None] * a[face] + (s1 * (1 - r2))[:, None] * b[face] + (s1 * r2)[:, None] * c[face]
        return pts, normal[face]

    def completed(self, p_base_object: np.ndarray, p_base_camera: np.ndarray, seed: int = 0) -> np.ndarray:
        pts, _ = self._surface
        step = max(self.surface_step_m, 0.003)
        keys = np.floor(pts / step).astype(np.int64)
        _, first = np.unique(keys, axis=0, return_index=True)
        return pts[np.sort(first)] + np.asarray(p_base_object, dtype=float)


def synthetic_source(obj) -> SyntheticBottle:
    """The synthetic cloud source of an object: a catalogue name, an object TOML or mesh file, or
    an ObjectSpec (a bottle's profile, or the mesh surface of any other object)."""
    from sharedgrasp.experiments.template_builder import object_source_spec
    from sharedgrasp.sim.objects import object_model

    spec = object_source_spec(obj)
    if spec.profile is not None:
        return SyntheticBottle(spec.profile)
    model = object_model(spec)
    return SyntheticMesh(model.profile, mesh=model.mesh)


@dataclass(frozen=True)
class HeatmapConfig:
    """Grid [m], threshold, eq. (9) scale ``k`` and the modelling parameters (module docstring)."""

    object_name: str = "bottle_blue"
    x_range_m: tuple[float, float] = (0.4, 0.9)
    y_range_m: tuple[float, float] = (-0.7, 0.3)
    z_range_m: tuple[float, float] = (0.5, 0.8)
    step_m: float = 0.01
    threshold: float = 0.05
    k: float = DEFAULT_PENALTY_K
    restarts: int = 2
    ik_max_iters: int = 200
    ik_restarts: int = 2
    scene: str = "single"  # the scene whose fixed head angles (the paper's "predefined angle") are used
    elevation_bin_deg: float = 5.0
    representative_azimuth_deg: float = 15.0
    representative_elevation_deg: float = 30.0
    representative_height_m: float = 0.04
    table_size_m: tuple[float, float] = (0.6, 0.6)
    num_samples: int = 500
    research_every_m: float = 0.10  # C-maximising search interval along a row [m]
    track_iters: int = 30  # iteration budget of a continued (warm-started) IK solve

    def validate(self) -> None:
        for name in ("x_range_m", "y_range_m", "z_range_m"):
            lo, hi = getattr(self, name)
            if not hi >= lo:
                raise ConfigError(f"{name} must be (low, high) with high >= low, got {(lo, hi)}")
        if not 0.001 <= self.step_m <= 1.0:
            raise ConfigError(f"step_m must be in [0.001, 1] m, got {self.step_m}")
        if not self.threshold >= 0.0:
            raise ConfigError(f"threshold must be >= 0, got {self.threshold}")
        if not self.k > 0.0:
            raise ConfigError(f"k must be > 0, got {self.k}")
        if self.restarts < 0:
            raise ConfigError(f"restarts must be >= 0, got {self.restarts}")

    def axes(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Grid axes [m]; endpoints included (x 0.4-0.9 at 1 cm: 51 values)."""

        def axis(lo: float, hi: float) -> np.ndarray:
            n = math.floor((hi - lo) / self.step_m + 1e-6) + 1
            return np.round(lo + self.step_m * np.arange(n), 6)

        return axis(*self.x_range_m), axis(*self.y_range_m), axis(*self.z_range_m)

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(to_dict(self), sort_keys=True).encode()).hexdigest()[:16]


# -- object-frame grasps -----------------------------------------------------------------------
def representatives(T_obj: np.ndarray, score: np.ndarray, cfg: HeatmapConfig) -> np.ndarray:
    """Indices of the best-scored grasp per (approach azimuth, approach elevation, height) bin."""
    if len(T_obj) == 0:
        return np.zeros(0, dtype=np.int64)
    a = T_obj[:, :3, 0]
    az = np.degrees(np.arctan2(a[:, 1], a[:, 0])) % 360.0
    el = np.degrees(np.arcsin(np.clip(a[:, 2], -1.0, 1.0)))
    keys = np.c_[
        np.floor(az / cfg.representative_azimuth_deg),
        np.floor((el + 90.0) / cfg.representative_elevation_deg),
        np.floor(T_obj[:, 2, 3] / cfg.representative_height_m),
    ].astype(np.int64)
    order = np.lexsort((-score, keys[:, 2], keys[:, 1], keys[:, 0]))
    k = keys[order]
    first = np.r_[True, np.any(k[1:] != k[:-1], axis=1)]
    return np.sort(order[first])


@dataclass
class ObjectGrasps:
    """Grasps in the object frame (origin at the bottom centre, z up, the camera on the -x side
    so the view azimuth is 0), one set per view elevation bin for raw clouds, one completed set.

    raw_T : list over elevation bins of (K_b, 4, 4); completed_T : (K, 4, 4);
    elevation_edges_deg : bin edges of the camera-to-object ray's depression angle [deg].
    counts : generator counts per set, before the representative reduction.
    """

    raw_T: list[np.ndarray]
    completed_T: np.ndarray
    elevation_edges_deg: np.ndarray
    centroid_height_m: float
    counts: dict[str, dict[str, int]] = field(default_factory=dict)

    def raw_bin(self, depression_deg: float) -> int:
        return int(
            np.clip(np.searchsorted(self.elevation_edges_deg, depression_deg) - 1, 0, len(self.raw_T) - 1)
        )


def view_angles(
    p_base_object: np.ndarray, p_base_camera: np.ndarray, centroid_height_m: float
) -> tuple[float, float]:
    """(azimuth [rad], depression [deg]) of the ray from the camera to the object's centroid."""
    v = np.asarray(p_base_object, float) + np.array([0.0, 0.0, centroid_height_m]) - p_base_camera
    return math.atan2(v[1], v[0]), math.degrees(math.atan2(-v[2], math.hypot(v[0], v[1])))


def build_object_grasps(
    cfg: HeatmapConfig, source, p_base_camera: np.ndarray, height_m: float, seed: int
) -> ObjectGrasps:
    """Generate raw grasps per elevation bin and completed grasps, in the object frame."""
    from sharedgrasp.grasping.candidates import CandidateConfig, GraspCandidateGenerator
    from sharedgrasp.grasping.gripper import load_gripper

    xs, ys, zs = cfg.axes()
    centroid_h = 0.5 * height_m
    corners = [(x, y, z) for x in (xs[0], xs[-1]) for y in (ys[0], ys[-1]) for z in (zs[0], zs[-1])]
    corners += [(x, y, z) for x in xs for y in ys[:: max(1, len(ys) // 8)] for z in (zs[0], zs[-1])]
    dep = [view_angles(np.array(c), p_base_camera, centroid_h)[1] for c in corners]
    dists = [np.linalg.norm(np.array(c) + np.array([0.0, 0.0, centroid_h]) - p_base_camera) for c in corners]
    lo = math.floor(min(dep) / cfg.elevation_bin_deg) * cfg.elevation_bin_deg
    hi = math.ceil(max(dep) / cfg.elevation_bin_deg) * cfg.elevation_bin_deg
    edges = np.arange(lo, hi + 0.5 * cfg.elevation_bin_deg, cfg.elevation_bin_deg)
    if len(edges) < 2:
        edges = np.array([lo, lo + cfg.elevation_bin_deg])
    dist = float(np.median(dists))
    gen = GraspCandidateGenerator(load_gripper(), CandidateConfig(num_samples=cfg.num_samples))
    origin = np.zeros(3)
    centroid = np.array([0.0, 0.0, centroid_h])

    def camera_at(depression_deg: float) -> np.ndarray:
        e = math.radians(depression_deg)
        return centroid + dist * np.array([-math.cos(e), 0.0, math.sin(e)])

    raw_T, counts = [], {}
    for b in range(len(edges) - 1):
        cam = camera_at(0.5 * (edges[b] + edges[b + 1]))
        c = gen.generate(source.raw(origin, cam, seed + b), p_base_camera=cam, table_top_z=0.0, seed=seed + b)
        raw_T.append(c.T_base_grasp[representatives(c.T_base_grasp, c.score, cfg)])
        counts[f"raw_bin{b}"] = {**c.counts, "representatives": len(raw_T[-1])}
    cam = camera_at(float(np.median(dep)))
    c = gen.generate(source.completed(origin, cam, seed), p_base_camera=None, table_top_z=0.0, seed=seed)
    completed_T = c.T_base_grasp[representatives(c.T_base_grasp, c.score, cfg)]
    counts["completed"] = {**c.counts, "representatives": len(completed_T)}
    return ObjectGrasps(raw_T, completed_T, edges, centroid_h, counts)


def place(T_obj: np.ndarray, p_base_object: np.ndarray, azimuth_rad: float) -> np.ndarray:
    """Object-frame grasps (K, 4, 4) placed at ``p_base_object`` with the view azimuth applied."""
    T = np.tile(np.eye(4), (len(T_obj), 1, 1))
    Rz = rot_z(azimuth_rad)
    T[:, :3, :3] = Rz @ T_obj[:, :3, :3]
    T[:, :3, 3] = T_obj[:, :3, 3] @ Rz.T + p_base_object
    return T


# -- evaluation of one grid row ----------------------------------------------------------------
STATUS_NAMES = ("ok", "no_candidates", "out_of_reach", "unreachable", "arm_table_collision")


@dataclass
class _Track:
    """Per-candidate IK solutions carried along a row: ``key`` of the candidate set, ``Q`` (K, 7)."""

    key: int
    Q: np.ndarray
    ok: np.ndarray


class RowEvaluator:
    """Best C per position of a grid row (fixed x and z, y varying), for both conditions.

    IK rule. At the first cell of a row, whenever the candidate set changes (the raw view's
    elevation bin), at every cell where no candidate's solution could be continued, and every
    ``research_every_m`` along the row, the C-maximising search
    (``ArmChain.search``: IK from the seed, then random restarts over the self-motion, best C
    kept) runs on every candidate within the arm's reach sphere. In between, each reached
    candidate's solution is continued from the neighbouring cell (warm-started damped least
    squares IK, no restarts), and at a search cell a candidate keeps the better of its continued
    and its searched solution. The best C at a cell is that of the best reached candidate whose arm
    links clear the table (coal).
    """

    def __init__(self, cfg: HeatmapConfig, grasps: ObjectGrasps, p_base_camera: np.ndarray, chain=None):
        from sharedgrasp.grasping.collision import ArmTableChecker
        from sharedgrasp.kinematics.ik import reach_bound
        from sharedgrasp.kinematics.model import ArmModel

        self.cfg, self.grasps, self.camera = cfg, grasps, np.asarray(p_base_camera, float)
        self.arm = ArmModel()
        if chain is None:
            from sharedgrasp.kinematics.chain import ArmChain

            chain = ArmChain.from_model(self.arm)
        self.chain = chain
        self.table_checker = ArmTableChecker(self.arm)
        self.shoulder, self.reach = reach_bound(self.arm)
        self.axes = cfg.axes()
        self.research_every = max(1, round(cfg.research_every_m / cfg.step_m))

    def _cell(self, T: np.ndarray, key: int, track: _Track | None, research: bool, table, seed: int):
        """(best C, status, new track) at one cell for candidate poses ``T`` (K, 4, 4)."""
        cfg, K = self.cfg, len(T)
        if K == 0:
            return 0.0, "no_candidates", None
        near = np.linalg.norm(T[:, :3, 3] - self.shoulder, axis=1) <= self.reach
        if not near.any():
            return 0.0, "out_of_reach", None
        same = track is not None and track.key == key
        Q = track.Q.copy() if same else np.tile(self.arm.q_prefer, (K, 1))
        ok = np.zeros(K, dtype=bool)
        C = np.zeros(K)
        if same:
            idx = np.flatnonzero(track.ok & near)
            if len(idx):
                r = self.chain.ik(T[idx], Q[idx], max_iters=cfg.track_iters, restarts=0, seed=seed)
                good = idx[r.success]
                Q[good] = r.q[r.success]
                ok[good] = True
                C[good] = self.chain.penalized_manipulability(Q[good], k=cfg.k)
        if research or not same or not ok.any():  # nothing continued: look again at every cell
            idx = np.flatnonzero(near)
            q_seed = Q[np.argmax(np.where(ok, C, -1.0))] if ok.any() else self.arm.q_prefer
            res = self.chain.search(T[idx], q_seed, k=cfg.k, use_penalty=True, restarts=cfg.restarts, seed=seed,
                                    max_iters=cfg.ik_max_iters, ik_restarts=cfg.ik_restarts)  # fmt: skip
            reach = np.asarray(res.reachable, dtype=bool)
            Cs = np.asarray(res.penalized, dtype=float)
            better = reach & (~ok[idx] | (Cs > C[idx]))
            Q[idx[better]] = res.q[better]
            C[idx[better]] = Cs[better]
            ok[idx[better]] = True
        new_track = _Track(key, Q, ok)
        if not ok.any():
            return 0.0, "unreachable", new_track
        for j in np.flatnonzero(ok)[np.argsort(-C[ok], kind="stable")]:
            if not self.table_checker.collides(Q[j], table):
                return float(C[j]), "ok", new_track
        return 0.0, "arm_table_collision", new_track

    def row(self, ix: int, iz: int, seed: int) -> dict[str, np.ndarray]:
        from sharedgrasp.grasping.collision import TableBox

        xs, ys, zs = self.axes
        out = {f"C_{c}": np.zeros(len(ys)) for c in CONDITIONS}
        out.update({f"status_{c}": np.zeros(len(ys), dtype=np.int8) for c in CONDITIONS})
        tracks: dict[str, _Track | None] = {c: None for c in CONDITIONS}
        for iy, y in enumerate(ys):
            p = np.array([xs[ix], y, zs[iz]])
            azimuth, depression = view_angles(p, self.camera, self.grasps.centroid_height_m)
            table = TableBox(float(p[2]), (float(p[0]), float(p[1])), tuple(self.cfg.table_size_m))
            b = self.grasps.raw_bin(depression)
            sets = {"raw": (b, self.grasps.raw_T[b]), "compensated": (0, self.grasps.completed_T)}
            for cond, (key, T_obj) in sets.items():
                research = iy % self.research_every == 0
                C, status, tracks[cond] = self._cell(place(T_obj, p, azimuth), key, tracks[cond], research, table,
                                                     seed + iy)  # fmt: skip
                out[f"C_{cond}"][iy] = C
                out[f"status_{cond}"][iy] = STATUS_NAMES.index(status)
        return out


# -- chunks, resume, summary -------------------------------------------------------------------
# One job of :mod:`sharedgrasp.jobs` per grid row (x, z): the worker builds its RowEvaluator once
# (the setup), computes rows and returns each as ``row.npz`` bytes; the driver writes
# ``chunks/x<ix>_z<iz>/row.npz``.
CHUNK_FILE = "row.npz"


def _row_job(evaluator: RowEvaluator, job: tuple[int, int, int]) -> dict[str, bytes]:
    ix, iz, seed = job
    t0 = time.perf_counter()
    result = evaluator.row(ix, iz, seed)
    result["seconds"] = np.array(time.perf_counter() - t0)  # this row's compute time [s]
    buffer = io.BytesIO()
    np.savez(buffer, digest=np.array(evaluator.cfg.digest()), **result)
    return {CHUNK_FILE: buffer.getvalue()}


def load_chunk(path: Path, digest: str) -> dict[str, np.ndarray]:
    """A finished chunk; :class:`AssetError` if it is corrupt or from other settings."""
    try:
        with np.load(path, allow_pickle=False) as f:
            data = {k: f[k] for k in f.files}
    except (OSError, ValueError) as exc:
        raise AssetError(f"heatmap chunk {path} is unreadable ({exc}); delete it to recompute") from exc
    if str(data.get("digest")) != digest:
        raise AssetError(
            f"heatmap chunk {path} was computed with other settings; run without --resume to start over"
        )
    return data


def chunk_id(ix: int, iz: int) -> str:
    return f"x{ix:03d}_z{iz:03d}"


def chunk_path(chunks_dir: Path, ix: int, iz: int) -> Path:
    return chunks_dir / chunk_id(ix, iz) / CHUNK_FILE


def area_counts(C: np.ndarray, threshold: float) -> dict[str, int]:
    """Positions with best C above ``threshold``: x-y cells (any height passes) and 3-D positions.

    C : shape (nx, ny, nz).
    """
    passed = C > threshold
    return {"xy_cells": int(passed.any(axis=2).sum()), "volume_cells": int(passed.sum())}


def distribution(C: np.ndarray) -> dict:
    flat = C.reshape(-1)
    pos = flat[flat > 0.0]
    qs = [0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 0.99, 1.0]
    hi = max(float(flat.max()) if flat.size else 0.0, 1e-9)
    counts, edges = np.histogram(flat, bins=np.linspace(0.0, hi, 21))
    return {
        "positions": int(flat.size),
        "with_feasible_grasp": int(pos.size),
        "quantiles_over_feasible": {str(q): float(np.quantile(pos, q)) for q in qs} if pos.size else {},
        "histogram": {"edges": [float(e) for e in edges], "counts": [int(c) for c in counts]},
    }


def _increase(raw: int, comp: int) -> float | None:
    return None if raw == 0 else 100.0 * (comp - raw) / raw


def summarize(cfg: HeatmapConfig, C: dict[str, np.ndarray], status: dict[str, np.ndarray], seconds: float,
              grasps: ObjectGrasps, head: tuple[float, float], camera: np.ndarray) -> dict:  # fmt: skip
    xs, ys, zs = cfg.axes()
    step2, step3 = cfg.step_m**2, cfg.step_m**3
    areas = {c: area_counts(C[c], cfg.threshold) for c in CONDITIONS}
    for a in areas.values():
        a["xy_area_m2"] = a["xy_cells"] * step2
        a["volume_m3"] = a["volume_cells"] * step3
    return {
        "positions": {
            "count": int(len(xs) * len(ys) * len(zs)),
            "shape": [len(xs), len(ys), len(zs)],
            "x_m": xs.tolist(),
            "y_m": ys.tolist(),
            "z_m": zs.tolist(),
            "meaning": "bottom centre of the upright object, on a table top at that height",
        },
        "area_raw": areas["raw"],
        "area_compensated": areas["compensated"],
        "increase_percent": {
            "xy": _increase(areas["raw"]["xy_cells"], areas["compensated"]["xy_cells"]),
            "volume": _increase(areas["raw"]["volume_cells"], areas["compensated"]["volume_cells"]),
            "paper_fig6": 124.0,
        },
        "threshold": cfg.threshold,
        "k": cfg.k,
        "k_rule": "Simox's single-joint k = 50 rescaled to 7 joints, 50 * 4**6 (sharedgrasp.kinematics.chain)",
        "ik_rule": (
            f"C-maximising ArmChain.search (IK from the seed: {cfg.ik_max_iters} iterations, {cfg.ik_restarts} "
            f"restarts on stall; then {cfg.restarts} solves from random configurations, the highest C kept) at "
            f"the start of each y row, every {cfg.research_every_m} m along it and wherever nothing could be "
            "continued; in between every reached "
            f"candidate's solution is continued from the neighbouring cell (warm-started IK, {cfg.track_iters} "
            "iterations), a search cell keeping the better of continued and searched; the best reached "
            "solution whose arm links clear the table (coal)"
        ),
        "seconds": seconds,
        "distribution_best_C": {c: distribution(C[c]) for c in CONDITIONS},
        "status_counts": {
            c: {n: int((status[c] == i).sum()) for i, n in enumerate(STATUS_NAMES)} for c in CONDITIONS
        },
        "model": {
            "clouds": "synthetic single-view Xtion clouds of the bottle from each position (raw) and their "
            "four-rotation template completion (compensated): sharedgrasp.grasping.coverage.SyntheticBottle",
            "visibility": "raw grasps are those generated on the view from the camera: the visible side turns "
            "with the azimuth of the camera-to-object ray; view depression binned by "
            f"{cfg.elevation_bin_deg} deg",
            "support": f"a {cfg.table_size_m[0]} x {cfg.table_size_m[1]} m table top at the object's base height, "
            "centred under the object, moving with it",
            "head_angles_rad": {"pan": head[0], "tilt": head[1], "from_scene": cfg.scene},
            "p_base_camera_m": [float(v) for v in camera],
            "candidates": grasps.counts,
        },
        "values_file": "heatmap_values.npz",
    }


def run_heatmap(cfg: HeatmapConfig, out_dir: str | Path, *, workers: int = 0, resume: bool = False, seed: int = 0,
                source=None, progress: bool = True, max_chunks: int | None = None, backend: Backend | None = None) -> dict:  # fmt: skip
    """Compute the heat map into ``out_dir`` (chunks, ``heatmap.json``, figures); returns the summary.

    source : a :class:`~sharedgrasp.grasping.coverage.CloudSource`; the synthetic bottle
        ``cfg.object_name`` when omitted.
    backend : a :mod:`sharedgrasp.jobs` backend; by default local processes, ``workers`` of them
        (0 = all cores, 1 = in this process). One job per grid row.
    resume : keep the finished rows in ``out_dir`` (of the same settings and seed); otherwise
        start over.
    max_chunks : stop after computing this many new chunks (what an interrupted run leaves).

    Returns the summary written to ``heatmap.json``, or ``{"complete": False, "missing_chunks": n,
    "failed": {row: error}}`` while rows are missing (nothing but the finished rows is written then).
    """
    from sharedgrasp.grasping.coverage import head_camera_pose
    from sharedgrasp.kinematics.model import ArmModel
    from sharedgrasp.sim.scene import load_scene_spec

    cfg.validate()
    t0 = time.perf_counter()
    out = Path(out_dir)
    chunks_dir = out / "chunks"
    if not resume:
        shutil.rmtree(chunks_dir, ignore_errors=True)
    chunks_dir.mkdir(parents=True, exist_ok=True)
    digest = cfg.digest()
    write_json_atomic(out / "config.json", {"seed": seed, "digest": digest, **to_dict(cfg)})
    source = source or synthetic_source(cfg.object_name)
    profile = source.profile
    arm = ArmModel()
    head_spec = load_scene_spec(cfg.scene).head
    head = (head_spec.pan_rad, head_spec.tilt_rad)
    camera = head_camera_pose(arm.full_model, *head)[:3, 3]
    grasps = build_object_grasps(cfg, source, camera, profile.height_m, seed)
    xs, ys, zs = cfg.axes()
    rows = [(ix, iz) for ix in range(len(xs)) for iz in range(len(zs))]
    jobs = [Job(chunk_id(ix, iz), (ix, iz, seed + 1000 * (ix * len(zs) + iz))) for ix, iz in rows]
    task = Task(_row_job, setup=RowEvaluator, setup_args=(cfg, grasps, camera))
    run = run_jobs(jobs, chunks_dir, task, design={"digest": digest, "seed": seed}, backend=backend or LocalBackend(workers),
                   progress=progress, desc="heatmap rows", unit="row", limit=max_chunks)  # fmt: skip
    C = {c: np.zeros((len(xs), len(ys), len(zs))) for c in CONDITIONS}
    status = {c: np.zeros((len(xs), len(ys), len(zs)), dtype=np.int8) for c in CONDITIONS}
    missing, row_seconds = 0, 0.0
    for ix, iz in rows:
        path = chunk_path(chunks_dir, ix, iz)
        if not path.exists():
            missing += 1
            continue
        data = load_chunk(path, digest)
        for c in CONDITIONS:
            C[c][ix, :, iz] = data[f"C_{c}"]
            status[c][ix, :, iz] = data[f"status_{c}"]
        row_seconds += float(data["seconds"]) if "seconds" in data else math.nan
    if missing:
        return {"complete": False, "missing_chunks": missing, "failed": run.failed}
    seconds = time.perf_counter() - t0
    summary = summarize(cfg, C, status, seconds, grasps, head, camera)
    summary["complete"] = True
    summary["resumed"] = resume
    # seconds: wall time of this invocation (a resumed one only computes the missing rows);
    # row_seconds_total: compute time summed over every row, whichever invocation computed it.
    summary["row_seconds_total"] = row_seconds
    tmp = out / ".heatmap_values.tmp.npz"
    np.savez_compressed(tmp, x_m=xs, y_m=ys, z_m=zs, C_raw=C["raw"], C_compensated=C["compensated"])
    tmp.replace(out / "heatmap_values.npz")
    write_json_atomic(out / "heatmap.json", summary)
    plot_heatmap(out, xs, ys, C, cfg.threshold)
    return summary


def plot_heatmap(
    out: Path, xs: np.ndarray, ys: np.ndarray, C: dict[str, np.ndarray], threshold: float
) -> None:
    """``fig6_heatmap.png`` (best C over heights on the x-y plane, both conditions) and ``best_c_hist.png``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sharedgrasp.experiments.figures import save_figure_atomic

    vmax = max(float(max(C[c].max() for c in CONDITIONS)), 1e-9)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.8), constrained_layout=True)
    hx = 0.5 * (xs[1] - xs[0]) if len(xs) > 1 else 0.005
    hy = 0.5 * (ys[1] - ys[0]) if len(ys) > 1 else 0.005
    extent = (ys[0] - hy, ys[-1] + hy, xs[0] - hx, xs[-1] + hx)  # pixel edges
    for ax, c, title in zip(
        axes, CONDITIONS, ("(a) without compensation", "(b) with compensation"), strict=True
    ):
        top = C[c].max(axis=2)
        im = ax.imshow(top, origin="lower", extent=extent, vmin=0.0, vmax=vmax, cmap="jet", aspect="equal")
        if (top > threshold).any() and (top <= threshold).any() and min(top.shape) > 1:
            ax.contour(ys, xs, top, levels=[threshold], colors="white", linewidths=1.0)
        ax.set_title(
            f"{title}\nbest C over z; C > {threshold} in {int((top > threshold).sum())} x-y cells",
            fontsize=10,
        )
        ax.set_xlabel("y [m]")
        ax.set_ylabel("x [m]")
        ax.invert_xaxis()
    fig.colorbar(im, ax=axes, label="best penalised manipulability C (eq. 10)", shrink=0.8)
    save_figure_atomic(fig, out / "fig6_heatmap.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4), constrained_layout=True)
    bins = np.linspace(0.0, vmax, 41)
    for c in CONDITIONS:
        ax.hist(C[c].reshape(-1), bins=bins, histtype="step", label=c)
    ax.axvline(threshold, color="k", linestyle="--", label=f"threshold {threshold}")
    ax.set_yscale("log")
    ax.set_xlabel("best C at a position")
    ax.set_ylabel("positions")
    ax.legend()
    save_figure_atomic(fig, out / "best_c_hist.png", dpi=120)
    plt.close(fig)


def penalty_comparison(
    out_dir: str | Path, *, scene: str = "single", num_samples: int = 500, seed: int = 0
) -> dict:
    """Fig. 5 evidence: the grasp selected with and without the joint-limit penalty.

    The scene's first object on its table, candidates on its completed cloud, selection by M
    alone (eq. 8) and by C = P M (eq. 10). Writes ``fig5_penalty.json`` (both choices: C, M, P,
    the joint angles and each joint's position in its range) and ``fig5_penalty.png`` (the joint
    positions of both solutions within their limits, and the candidate approach points).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sharedgrasp.experiments.figures import save_figure_atomic
    from sharedgrasp.grasping.candidates import CandidateConfig, GraspCandidateGenerator
    from sharedgrasp.grasping.collision import TableBox
    from sharedgrasp.grasping.coverage import head_camera_pose
    from sharedgrasp.grasping.gripper import load_gripper
    from sharedgrasp.grasping.selection import GraspSelector, SelectionConfig
    from sharedgrasp.kinematics.model import ARM_JOINTS, ArmModel
    from sharedgrasp.sim.scene import load_scene_spec

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    spec = load_scene_spec(scene)
    arm = ArmModel()
    camera = head_camera_pose(arm.full_model, spec.head.pan_rad, spec.head.tilt_rad)[:3, 3]
    placement = spec.objects[0]
    top = spec.table.top_height_m
    p_obj = np.array([placement.position_m[0], placement.position_m[1], top])
    cloud = synthetic_source(placement.object_spec()).completed(p_obj, camera, seed)
    cands = GraspCandidateGenerator(load_gripper(), CandidateConfig(num_samples=num_samples)).generate(
        cloud, table_top_z=top, seed=seed
    )
    table = TableBox(top, (float(p_obj[0]), float(p_obj[1])))
    lo, hi = arm.limits.lower, arm.limits.upper
    result = {"object": placement.key, "position_m": p_obj.tolist(), "candidates": len(cands)}
    fig, (ax_j, ax_p) = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    back = 0.12  # draw each grasp from its pre-grasp point, 12 cm back along the approach (DESIGN.md)
    pre = cands.T_base_grasp[:, :3, 3] - back * cands.T_base_grasp[:, :3, 0]
    ax_p.scatter(pre[:, 1], pre[:, 0], s=3, c="tab:blue", label="candidates (pre-grasp points)")
    for name, use_penalty, colour in (
        ("without_penalty", False, "tab:red"),
        ("with_penalty", True, "tab:green"),
    ):
        sel = GraspSelector(arm, config=SelectionConfig(use_penalty=use_penalty, seed=seed)).select(
            cands.T_base_grasp, table=table, rank_all=False
        )
        entry: dict = {"counts": sel.counts}
        if sel.best is not None:
            b = sel.best
            frac = (b.q - lo) / (hi - lo)
            entry.update({"C": b.C, "M": b.M, "P": b.P, "q_rad": b.q.tolist(),
                          "joint_range_fraction": dict(zip(ARM_JOINTS, frac.tolist(), strict=True)),
                          "T_base_grasp": b.T_base_grasp.tolist()})  # fmt: skip
            x = np.arange(len(ARM_JOINTS)) + (0.2 if use_penalty else -0.2)
            ax_j.bar(x, frac, width=0.4, color=colour, label=f"{name}: C={b.C:.3f}, M={b.M:.3f}, P={b.P:.2f}")
            a, g = b.T_base_grasp[:3, 0], b.T_base_grasp[:3, 3]
            ax_p.annotate("", xy=(g[1], g[0]), xytext=(g[1] - back * a[1], g[0] - back * a[0]),
                          arrowprops={"arrowstyle": "-|>", "color": colour, "lw": 2.5})  # fmt: skip
            ax_p.plot([], [], color=colour, lw=2.5, label=f"selected {name}")
        result[name] = entry
    ax_j.set_xticks(range(len(ARM_JOINTS)), [f"q{i + 1}" for i in range(len(ARM_JOINTS))])
    ax_j.axhline(0.0, color="k")
    ax_j.axhline(1.0, color="k")
    ax_j.set_ylabel("joint position within its limits (0 = lower, 1 = upper)")
    ax_j.legend(fontsize=8)
    ax_p.set_xlabel("y [m]")
    ax_p.set_ylabel("x [m]")
    ax_p.invert_xaxis()
    ax_p.set_aspect("equal")
    ax_p.legend(fontsize=8)
    fig.suptitle("Selected grasp without and with the joint-limit penalty (paper Fig. 5)")
    save_figure_atomic(fig, out / "fig5_penalty.png", dpi=110)
    plt.close(fig)
    write_json_atomic(out / "fig5_penalty.json", result)
    return result
