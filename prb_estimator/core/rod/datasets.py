"""
Reference data sets from the rod (the paper's "verifiable data", Sec. 3), their files and reader.

- Tip-load sets: the paper grid of Sec. 3.2 (6^5 = 7776 tip loads, Fx, Fy, Fz in [-4, 4] mN,
  My, Mz in [-250, 250] mN mm, six evenly spaced levels each, Mx = 0, on L = 50 mm, E = 350 MPa,
  I = 4.91e-2 mm^4) and seeded uniform random sets. CSV with the header `fx,fy,fz,mx,my,mz,x,y,z`
  (N, N m, m; loads in `prb_base`, x y z the tip position), one row per converged case; shapes
  optionally in an npz (`s`, `positions`, `loads`, `tips`, `converged`).
- Multi-load scenarios (like the paper's Fig. 4): a 110 mm manipulator with point forces at
  intermediate arc lengths and a tip load. JSON (the loads, the solved load-point positions, the
  tip and the shape at `shape_points` arc lengths), or CSV with one row per load point:
  `scenario,arc_length,fx,fy,fz,mx,my,mz,x,y,z` (the tip is the last row of each scenario).
"""
from __future__ import annotations

import csv
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from prb_estimator.core.input_files import (
    InputFileError,
    atomic_output,
    iter_csv_columns,
    write_text,
)

from .cosserat import DEFAULT_STEPS, PAPER_ROD, PointLoad, Rod, solve

TIP_COLUMNS = ('fx', 'fy', 'fz', 'mx', 'my', 'mz', 'x', 'y', 'z')
MULTI_COLUMNS = ('scenario', 'arc_length') + TIP_COLUMNS

#: the paper's Sec. 3.2 ranges: |F| components up to 4 mN, |My|, |Mz| up to 250 mN mm
PAPER_FORCE = 4e-3
PAPER_MOMENT = 0.25e-3
PAPER_LEVELS = 6
#: the multi-load manipulator of the paper's Fig. 4 (110 mm); load points are our choice
MULTI_LENGTH = 0.110
MULTI_ARC_LENGTHS = (0.040, 0.080)


# ----------------------------------------------------------------------------------------------
# Load sets
# ----------------------------------------------------------------------------------------------

def paper_grid(force: float = PAPER_FORCE, moment: float = PAPER_MOMENT,
               levels: int = PAPER_LEVELS) -> np.ndarray:
    """
    (levels^5, 6) tip loads (fx, fy, fz, mx, my, mz).

    Np.linspace(-a, a, levels) for Fx, Fy, Fz (a = force) and My, Mz (a = moment), Mx = 0; Fx
    varies slowest, Mz fastest.
    """
    return np.concatenate(list(iter_paper_grid(force, moment, levels, chunk=None)))


def iter_paper_grid(
    force: float = PAPER_FORCE,
    moment: float = PAPER_MOMENT,
    levels: int = PAPER_LEVELS,
    chunk: int | None = 65536,
):
    """Yield the rows of :func:`paper_grid` in order, `chunk` rows at a time (None: all)."""
    if int(levels) != levels or levels < 1:
        raise ValueError(f'levels must be a positive integer, got {levels!r}')
    n = int(levels)
    f = np.linspace(-force, force, n)
    m = np.linspace(-moment, moment, n)
    total = n ** 5
    step = total if chunk is None else int(chunk)
    for i0 in range(0, total, step):
        idx = np.unravel_index(np.arange(i0, min(i0 + step, total)), (n,) * 5)   # Fx slowest
        yield np.stack(
            [f[idx[0]], f[idx[1]], f[idx[2]], np.zeros(len(idx[0])), m[idx[3]], m[idx[4]]], axis=1
        )


def _range(value, name):
    """Return a range from a (lo, hi) pair, a scalar a meaning (-a, a), or three such → (3, 2)."""
    a = np.asarray(value, dtype=float)
    if a.ndim == 0:
        a = np.array([-abs(a), abs(a)])
    if a.shape == (2,):
        a = np.broadcast_to(a, (3, 2))
    if a.shape != (3, 2) or not np.all(np.isfinite(a)) or np.any(a[:, 0] > a[:, 1]):
        raise ValueError(
            f'{name} must be A, (LO, HI) or three (LO, HI) pairs with LO <= HI, got {value!r}'
        )
    return np.array(a)


def random_loads(n: int, seed: int = 0, force_range=PAPER_FORCE, moment_range=PAPER_MOMENT,
                 torsion_range=0.0) -> np.ndarray:
    """
    (n, 6) tip loads, each component uniform in its range (seeded).

    Ranges as in `_range`: a scalar a is [-a, a]; the torsion Mx defaults to 0 (like the paper).
    """
    return np.concatenate(
        list(iter_random_loads(n, seed, force_range, moment_range, torsion_range, chunk=None))
    )


def iter_random_loads(n: int, seed: int = 0, force_range=PAPER_FORCE, moment_range=PAPER_MOMENT,
                      torsion_range=0.0, chunk: int | None = 65536):
    """
    Yield the rows of :func:`random_loads`, `chunk` rows at a time (None: all at once).

    The same numbers: one generator drawn in order.
    """
    if int(n) != n or n < 1:
        raise ValueError(f'the number of random cases must be a positive integer, got {n!r}')
    fr = _range(force_range, 'force_range')
    mr = _range(moment_range, 'moment_range')
    tr = _range(torsion_range, 'torsion_range')[0]
    mr[0] = tr
    lo = np.concatenate([fr[:, 0], mr[:, 0]])
    hi = np.concatenate([fr[:, 1], mr[:, 1]])
    rng = np.random.default_rng(seed)
    step = int(n) if chunk is None else int(chunk)
    for i0 in range(0, int(n), step):
        yield lo + (hi - lo) * rng.random((min(step, int(n) - i0), 6))


# ----------------------------------------------------------------------------------------------
# Progress line
# ----------------------------------------------------------------------------------------------

class Progress:
    """A `progress(done, total)` callback printing 'label: done/total cases, rate, ETA'."""

    def __init__(self, label: str = 'rod', stream=None, enabled: bool = True):
        self.label, self.stream, self.enabled = label, stream or sys.stderr, enabled
        self.t0 = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        dt = time.perf_counter() - self.t0
        rate = done / dt if dt > 0 else float('inf')
        eta = (total - done) / rate if rate > 0 else float('nan')
        end = '\n' if done >= total else ''
        self.stream.write(f'\r{self.label}: {done}/{total} cases, {rate:.0f} cases/s, '
                          f'ETA {eta:.1f} s, elapsed {dt:.1f} s   {end}')
        self.stream.flush()


# ----------------------------------------------------------------------------------------------
# Tip-load data sets
# ----------------------------------------------------------------------------------------------

@dataclass
class TipDataset:
    """Tip loads (N, 6) and the rod's tip positions (N, 3); shapes if requested."""

    loads: np.ndarray
    tips: np.ndarray
    converged: np.ndarray
    residual: np.ndarray
    steps: int
    s: Optional[np.ndarray] = None
    positions: Optional[np.ndarray] = None
    wall_time: float = 0.0


def tip_dataset(loads, rod: Rod = PAPER_ROD, steps: int = DEFAULT_STEPS, shapes: bool = False,
                chunk_size: int = 2048, progress=None) -> TipDataset:
    """Solve the rod for every tip load row (fx, fy, fz, mx, my, mz)."""
    loads = np.asarray(loads, dtype=float)
    if loads.ndim != 2 or loads.shape[1] != 6 or loads.shape[0] == 0:
        raise ValueError(f'loads must have shape (N, 6), got {loads.shape}')
    t0 = time.perf_counter()
    sol = solve(rod, loads[:, :3], loads[:, 3:], steps=steps, chunk_size=chunk_size,
                store_shape=shapes, progress=progress)
    return TipDataset(loads=loads, tips=sol.tip_position, converged=sol.converged,
                      residual=sol.residual, steps=sol.steps,
                      s=sol.s if shapes else None, positions=sol.positions if shapes else None,
                      wall_time=time.perf_counter() - t0)


def concatenate_tip_datasets(parts) -> TipDataset:
    """One TipDataset of chunks solved one after the other (same steps)."""
    def cat(name):
        if getattr(parts[0], name) is None:
            return None
        return np.concatenate([getattr(p, name) for p in parts])

    return TipDataset(
        loads=cat('loads'),
        tips=cat('tips'),
        converged=cat('converged'),
        residual=cat('residual'),
        steps=parts[0].steps,
        s=parts[0].s,
        positions=cat('positions'),
        wall_time=sum(p.wall_time for p in parts),
    )


def _write_rows(path, header, rows):
    with atomic_output(path, newline='') as fh:
        write_rows(fh, header, rows)


def write_rows(fh, header, rows) -> None:
    """Write CSV rows (numbers as shortest round-trip text) to an open file; header if given."""
    w = csv.writer(fh)
    if header:
        w.writerow(header)
    for r in rows:
        w.writerow([v if isinstance(v, str) else repr(float(v)) for v in r])


def write_tip_csv(path, loads, tips) -> None:
    """Return CSV with the header fx,fy,fz,mx,my,mz,x,y,z (SI), one row per case."""
    loads, tips = np.asarray(loads, dtype=float), np.asarray(tips, dtype=float)
    if loads.shape[0] != tips.shape[0] or loads.shape[1:] != (6,) or tips.shape[1:] != (3,):
        raise ValueError(f'need loads (N, 6) and tips (N, 3), got {loads.shape} and {tips.shape}')
    _write_rows(path, TIP_COLUMNS, np.concatenate([loads, tips], axis=1))


def read_tip_csv(path):
    """
    Read a tip data set CSV → (loads (N, 6), tips (N, 3)).

    Columns are found by name (any order, extra columns ignored); every value must be a finite
    number (InputFileError naming the line and column otherwise).
    """
    chunks = [c for _, c in iter_csv_columns(path, TIP_COLUMNS)]
    if not chunks:
        raise InputFileError(f'{path}: no data rows')
    data = np.concatenate(chunks)
    return data[:, :6], data[:, 6:]


def write_shapes_npz(path, ds: TipDataset) -> None:
    if ds.positions is None:
        raise ValueError('the data set has no shapes (solve with shapes=True)')
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(path, s=ds.s, positions=ds.positions, loads=ds.loads, tips=ds.tips,
                        converged=ds.converged, steps=ds.steps)


def read_shapes_npz(path) -> dict:
    with np.load(path) as z:
        out = {k: z[k] for k in z.files}
    for k in ('s', 'positions', 'loads', 'tips'):
        if k not in out:
            raise ValueError(f'{path}: not a shapes file (no "{k}")')
    return out


# ----------------------------------------------------------------------------------------------
# Multi-load scenarios (Fig. 4)
# ----------------------------------------------------------------------------------------------

@dataclass
class MultiLoadScenario:
    """Point forces (and moments) at intermediate arc lengths plus a tip load, SI, `prb_base`."""

    arc_lengths: Sequence[float]
    forces: np.ndarray                 # (P, 3)
    tip_force: np.ndarray              # (3,)
    tip_moment: np.ndarray             # (3,)
    moments: Optional[np.ndarray] = None   # (P, 3)
    name: str = ''


def fig4_scenarios(arc_lengths=MULTI_ARC_LENGTHS) -> list:
    """
    Three scenarios after the paper's Fig. 4 (110 mm).

    Case (a) has the loads printed in the figure caption: F1 = (0, 5.15, 0) mN, F2 = (0, 0, 4.91)
    mN, F3 = (0, 0, -1) mN, M3 = (0, 100, -100) mN mm. The caption of (b) and (c) is garbled in the
    text we have and the load points P1, P2 are not given: (b) takes F1 = (0, 2.69, -2.66) mN from
    it, the rest of (b) and (c) and the arc lengths are our choice.
    """
    mN, mNmm = 1e-3, 1e-6
    return [
        MultiLoadScenario(
            arc_lengths,
            np.array([[0, 5.15, 0], [0, 0, 4.91]]) * mN,
            np.array([0, 0, -1.0]) * mN,
            np.array([0, 100, -100.0]) * mNmm,
            name='fig4a',
        ),
        MultiLoadScenario(
            arc_lengths,
            np.array([[0, 2.69, -2.66], [0, 0, -1.5]]) * mN,
            np.array([0, 0, -1.0]) * mN,
            np.array([0, 100, -100.0]) * mNmm,
            name='fig4b',
        ),
        MultiLoadScenario(
            arc_lengths,
            np.array([[0, 5.15, 0], [0, -2.0, 2.0]]) * mN,
            np.array([0, 1.0, 0]) * mN,
            np.array([0, -100, 100.0]) * mNmm,
            name='fig4c',
        ),
    ]


def random_multi_load(n: int, seed: int = 0, arc_lengths=MULTI_ARC_LENGTHS,
                      force_range=5e-3, tip_force_range=PAPER_FORCE,
                      tip_moment_range=PAPER_MOMENT) -> list:
    """Return n scenarios of uniform random point forces at `arc_lengths` and a random tip load."""
    if int(n) != n or n < 1:
        raise ValueError(f'the number of scenarios must be a positive integer, got {n!r}')
    arcs = [float(s) for s in arc_lengths]
    fr = _range(force_range, 'force_range')
    tf = _range(tip_force_range, 'tip_force_range')
    tm = _range(tip_moment_range, 'tip_moment_range')
    tm[0] = 0.0
    rng = np.random.default_rng(seed)
    u = lambda r, shape: r[:, 0] + (r[:, 1] - r[:, 0]) * rng.random(shape)  # noqa: E731
    return [MultiLoadScenario(arcs, u(fr, (len(arcs), 3)), u(tf, 3), u(tm, 3), name=f'random{i}')
            for i in range(int(n))]


@dataclass
class MultiLoadResult:
    scenarios: list
    rod: Rod
    load_points: np.ndarray     # (N, P + 1, 3): positions of the load points, tip last
    tips: np.ndarray            # (N, 3)
    shape_s: np.ndarray         # (S,)
    shapes: np.ndarray          # (N, S, 3)
    converged: np.ndarray       # (N,)
    steps: int
    s: Optional[np.ndarray] = None
    positions: Optional[np.ndarray] = None


def multi_load_dataset(scenarios, rod: Rod, steps: int = DEFAULT_STEPS, shape_points: int = 25,
                       progress=None) -> MultiLoadResult:
    """Solve each scenario (batched where the load points coincide)."""
    scenarios = list(scenarios)
    if not scenarios:
        raise ValueError('no scenarios')
    if int(shape_points) != shape_points or shape_points < 2:
        raise ValueError('shape_points must be an integer >= 2')
    groups = {}
    for i, sc in enumerate(scenarios):
        groups.setdefault(tuple(float(s) for s in sc.arc_lengths), []).append(i)
    N = len(scenarios)
    P = {len(k) for k in groups}
    if len(P) != 1:
        raise ValueError('all scenarios need the same number of load points')
    P = P.pop()
    shape_s = np.linspace(0.0, rod.length, int(shape_points))
    load_points = np.zeros((N, P + 1, 3))
    tips = np.zeros((N, 3))
    shapes = np.zeros((N, shape_points, 3))
    conv = np.zeros(N, dtype=bool)
    done = 0
    steps_used = 0
    for arcs, idx in groups.items():
        sc = [scenarios[i] for i in idx]
        forces = np.array([np.asarray(s.forces, dtype=float).reshape(P, 3) for s in sc])
        moments = np.array([np.zeros((P, 3)) if s.moments is None
                            else np.asarray(s.moments, dtype=float).reshape(P, 3) for s in sc])
        pls = [PointLoad(arcs[k], forces[:, k], moments[:, k]) for k in range(P)]
        sol = solve(
            rod,
            np.array([s.tip_force for s in sc], dtype=float),
            np.array([s.tip_moment for s in sc], dtype=float),
            point_loads=pls,
            steps=steps,
        )
        steps_used = sol.steps
        for k, a in enumerate(arcs):
            load_points[idx, k] = sol.sample([a])[:, 0]
        load_points[idx, P] = sol.tip_position
        tips[idx] = sol.tip_position
        shapes[idx] = sol.sample(shape_s)
        conv[idx] = sol.converged
        done += len(idx)
        if progress is not None:
            progress(done, N)
    return MultiLoadResult(scenarios, rod, load_points, tips, shape_s, shapes, conv, steps_used)


def write_multi_load(path, res: MultiLoadResult) -> None:
    """Write JSON (path ending in .json) or CSV (one row per load point, tip last)."""
    path = Path(path)
    rows = []
    for i, sc in enumerate(res.scenarios):
        P = len(sc.arc_lengths)
        mom = np.zeros((P, 3)) if sc.moments is None else np.asarray(sc.moments, dtype=float)
        for k in range(P):
            rows.append([sc.name or str(i), sc.arc_lengths[k], *np.asarray(sc.forces)[k], *mom[k],
                         *res.load_points[i, k]])
        rows.append(
            [sc.name or str(i), res.rod.length, *sc.tip_force, *sc.tip_moment, *res.tips[i]]
        )
    if path.suffix.lower() == '.json':
        doc = {
            'length': res.rod.length, 'youngs_modulus': res.rod.youngs_modulus,
            'second_moment': res.rod.second_moment, 'poisson': res.rod.poisson, 'steps': res.steps,
            'scenarios': [{
                'name': sc.name or str(i),
                'point_loads': [{'arc_length': float(sc.arc_lengths[k]),
                                 'force': np.asarray(sc.forces, dtype=float)[k].tolist(),
                                 'moment': (np.zeros(3) if sc.moments is None
                                            else np.asarray(sc.moments, dtype=float)[k]).tolist(),
                                 'position': res.load_points[i, k].tolist()}
                                for k in range(len(sc.arc_lengths))],
                'tip_force': np.asarray(sc.tip_force, dtype=float).tolist(),
                'tip_moment': np.asarray(sc.tip_moment, dtype=float).tolist(),
                'tip_position': res.tips[i].tolist(),
                'shape_arc_lengths': res.shape_s.tolist(),
                'shape': res.shapes[i].tolist(),
                'converged': bool(res.converged[i]),
            } for i, sc in enumerate(res.scenarios)],
        }
        write_text(path, json.dumps(doc, indent=1))
    else:
        _write_rows(path, MULTI_COLUMNS, rows)


def read_multi_load_json(path) -> dict:
    doc = json.loads(Path(path).read_text())
    if 'scenarios' not in doc:
        raise ValueError(f'{path}: not a multi-load reference file (no "scenarios")')
    return doc
