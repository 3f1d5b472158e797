"""
The simulated rig without ROS.

Coil currents → field and gradient at the magnet (the coil model, evaluated at the solved tip) →
equilibrium of the reference rod with the fixtures and the magnetic and weight tip load (the truth,
warm-started frame to frame) → reaction forces and the force sensors' readings.

Frames: the rod lives in `prb_base`; the coils in `world`; `base_pose` maps one to the other.
The fixtures are placed, as in the paper's Sec. 4.3, where the manipulator rests at zero field
(under its own magnet's weight), so their reactions vanish at zero field.

For the `lab` realism (prb_estimator.core.sim.realism) the rig also has: a magnet of finite length
`magnet_length` that is a rigid body over the end of the tube (the flexible rod is
length − magnet_length; the field is evaluated, and the magnetic force and the magnet's weight act,
at the magnet's centre), a tilted dipole (`dipole_direction` in the end's body frame), the tube's
own weight (`linear_density`), compliant fixtures (`fixture_compliance`, m/N) and whatever coil
model it is given (the truth's Biot–Savart loops with gain errors).

Obstacles (`RigConfig.obstacles`, :mod:`prb_estimator.core.rod.obstacles`): rigid rings or walls
the estimator is not told about. With any, each rod solve of the fixed-point is
:func:`~prb_estimator.core.rod.obstacles.solve_with_obstacles` with the same loads (magnet, tip
weight, gravity, fixtures, the tube's weight), warm-started from the previous solve's active set
and rod state (it falls back to its load ramp from rest when that fails), and the truth carries
the obstacles' contacts: frictionless point contacts of the tube's surface (radius
`tube_radius`) on the flexible part of the tube, s in [0, length − magnet_length]; the magnet
body beyond is not tested against them. Without obstacles the rig solves exactly as before.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from prb_estimator.core.coils.model import CoilModel
from prb_estimator.core.model import catheter
from prb_estimator.core.rod import cosserat as rod_model
from prb_estimator.core.rod import obstacles as obstacle_model


@dataclass
class SensorModel:
    """
    A K3D40 reading.

    U-space crosstalk, a constant offset (tare removes it) and white noise, all in N on the
    sensor's axes (parallel to prb_base here).
    """

    offset: np.ndarray = field(default_factory=lambda: np.zeros(3))
    crosstalk: np.ndarray = field(default_factory=lambda: np.eye(3))
    noise: float = 0.0        # N, standard deviation per axis and sample

    def read(self, force_on_sensor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        return self.crosstalk @ force_on_sensor + self.offset + rng.normal(0.0, self.noise, 3)


@dataclass
class RigConfig:
    length: float = catheter.LENGTH
    youngs_modulus: float = catheter.YOUNGS_MODULUS
    second_moment: float = catheter.SECOND_MOMENT
    poisson: float = catheter.POISSON
    contact_arc_lengths: tuple = catheter.CONTACT_ARC_LENGTHS
    # lateral shift of each fixture from rest, m
    fixture_offsets: tuple = ((0.0, 0.0, 0.0), (0.0, 0.0, 0.0))
    dipole_moment: float = catheter.DIPOLE_MOMENT
    magnet_mass: float = catheter.MAGNET_MASS
    gravity_world: tuple = catheter.GRAVITY
    base_position: tuple = (-0.08, 0.0, 0.0)
    base_rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    steps: int = 24
    shape_points: int = 41
    tol: float = 1e-8                # rod residual (dimensionless: force / (EI/L²), position / L)
    field_passes: int = 6            # fixed-point passes on the tip position (field at the magnet)
    # m: tip motion between passes that ends them (ΔB = G Δp ≈ 2 µT)
    tip_tolerance: float = 5e-6
    # m: rigid magnet over the end of the tube (0 = a point magnet at the tip)
    magnet_length: float = 0.0
    # unit dipole in the end's body frame (d1 = tube axis)
    dipole_direction: tuple = (1.0, 0.0, 0.0)
    linear_density: float = 0.0      # kg/m: the tube's own weight
    fixture_compliance: float = 0.0  # m/N: the fixtures yield to their reactions
    # rigid obstacles in prb_base (rod.obstacles.Obstacle: Ring, Wall) the tube may press on
    obstacles: tuple = ()
    tube_radius: float = catheter.TUBE_RADIUS   # m: the tube's outer radius against them


@dataclass
class Truth:
    """One solved state of the rig (SI, prb_base unless said)."""

    currents: np.ndarray
    shape: np.ndarray              # (N, 3) centreline
    frames: np.ndarray             # (N, 3, 3) rotations along it
    tip_position: np.ndarray
    tip_rotation: np.ndarray
    contact_forces: np.ndarray     # (k, 3) force each fixture exerts on the manipulator
    field_world: np.ndarray        # at the magnet's centre
    gradient_world: np.ndarray
    tip_force: np.ndarray
    tip_moment: np.ndarray
    converged: bool
    solve_time: float
    # the obstacles' contacts (rod.obstacles.Contact), base to tip; empty without obstacles
    obstacle_contacts: tuple = ()

    @property
    def obstacle_arc_lengths(self) -> np.ndarray:
        """Return the obstacle contacts' arc lengths (k,), m from the clamp."""
        return np.array([c.arc_length for c in self.obstacle_contacts], dtype=float)

    @property
    def obstacle_points(self) -> np.ndarray:
        """Return the obstacle contacts' points on the centreline (k, 3), m."""
        return np.array([c.point for c in self.obstacle_contacts], dtype=float).reshape(-1, 3)

    @property
    def obstacle_forces(self) -> np.ndarray:
        """Return the forces the obstacles exert on the tube (k, 3), N."""
        return np.array([c.force for c in self.obstacle_contacts], dtype=float).reshape(-1, 3)


class SimRig:
    def __init__(self, config: RigConfig, coils: CoilModel):
        self.cfg, self.coils = config, coils
        c = config
        if not 0.0 <= c.magnet_length < 0.5 * c.length:
            raise ValueError(f'magnet_length must be in [0, length/2), got {c.magnet_length}')
        self.flex_length = c.length - c.magnet_length          # the flexible part of the tube
        self.rod = rod_model.Rod(self.flex_length, c.youngs_modulus, c.second_moment,
                                 poisson=c.poisson, linear_density=c.linear_density)
        self.R = np.asarray(c.base_rotation, dtype=float)
        self.p = np.asarray(c.base_position, dtype=float)
        self.g_base = self.R.T @ np.asarray(c.gravity_world, dtype=float)
        self._guess = None
        self.currents = np.zeros(coils.n_coils)
        # fixtures where the rod rests at zero field, plus the configured lateral offsets
        if any(s >= self.flex_length for s in c.contact_arc_lengths):
            raise ValueError('fixtures must hold the flexible tube, not the magnet')
        zero = rod_model.TipMagnet(0.0, field=np.zeros(3), gradient=np.zeros((3, 3)),
                                   offset=0.5 * c.magnet_length)
        rest = rod_model.solve(self.rod, magnet=zero, tip_mass=c.magnet_mass, gravity=self.g_base,
                               steps=c.steps)
        if not rest.converged[0]:
            raise RuntimeError('the rod at rest did not converge')
        held = (rest.sample(c.contact_arc_lengths)[0] if len(c.contact_arc_lengths)
                else np.zeros((0, 3)))
        self._rest_centre = self._centre(rest)
        offsets = np.asarray(c.fixture_offsets, dtype=float).reshape(-1, 3)
        self.fixture_targets = held + offsets[:len(held)]
        self.fixtures = [rod_model.Fixture(s, t, compliance=c.fixture_compliance)
                         for s, t in zip(c.contact_arc_lengths, self.fixture_targets)]
        self.obstacles = tuple(c.obstacles)
        for i, o in enumerate(self.obstacles):
            if not isinstance(o, obstacle_model.Obstacle):
                raise TypeError(f'obstacles[{i}] must be an Obstacle, got {type(o).__name__}')
        if self.obstacles:
            P = rest.sample(np.linspace(0.0, self.flex_length, 329))[0]
            inside = [i for i, o in enumerate(self.obstacles)
                      if float(o.gap(P, c.tube_radius).min()) < 0.0]
            if inside:
                raise ValueError(f'the tube at rest is inside obstacle(s) {inside}')
        self._obstacle_warm = None      # the last converged obstacle solve: the next one's start
        self.rest = rest                # the rod at zero field (a layout places obstacles on it)
        self.truth = None

    def _centre(self, sol) -> np.ndarray:
        """Return the magnet's centre (prb_base): half its length beyond the flexible rod's end."""
        return sol.tip_position[0] + 0.5 * self.cfg.magnet_length * sol.tip_rotation[0][:, 0]

    # field at tip positions given in prb_base
    def _field_fn(self, positions_base: np.ndarray):
        pw = positions_base @ self.R.T + self.p
        A_B, A_G = self.coils.matrices(pw)                    # (B, 3, n), (B, 3, 3, n)
        Bw = A_B @ self.currents
        Gw = A_G @ self.currents
        Bb = Bw @ self.R                                       # Rᵀ B for every row
        Gb = np.einsum('ji,bjk,kl->bil', self.R, Gw, self.R)   # Rᵀ G R
        return Bb, Gb

    def field_at(self, position_base: np.ndarray):
        """Return the field and gradient in world at a point in prb_base, for the currents."""
        pw = self.R @ position_base + self.p
        A_B, A_G = self.coils.matrices(pw[None])
        return (A_B @ self.currents)[0], (A_G @ self.currents)[0]

    def loads(self, field_base=None, gradient_base=None, field_fn=None) -> dict:
        """
        Return the rod's loads for a field (T) and gradient (T/m) at the magnet, in prb_base.

        The keyword arguments of :func:`~prb_estimator.core.rod.cosserat.solve` and of
        :func:`~prb_estimator.core.rod.obstacles.solve_with_obstacles` (magnet, tip mass,
        gravity, fixtures, steps) for that field; or, with `field_fn` (positions (B, 3) in
        prb_base → field (B, 3), gradient (B, 3, 3) in prb_base), for the field evaluated at the
        solved magnet's centre.
        """
        c = self.cfg
        if field_fn is None:
            field = dict(field=np.asarray(field_base, dtype=float),
                         gradient=np.asarray(gradient_base, dtype=float))
        else:
            field = dict(field_fn=field_fn)
        magnet = rod_model.TipMagnet(c.dipole_moment, offset=0.5 * c.magnet_length,
                                     direction=c.dipole_direction, **field)
        return dict(fixtures=self.fixtures, magnet=magnet, tip_mass=c.magnet_mass,
                    gravity=self.g_base, steps=c.steps)

    def _solve_obstacles(self):
        """
        Return (rod solution, converged, contacts) against the obstacles for the currents.

        One solve with the field evaluated at the solved magnet's centre (the rod's Newton
        carries dB = G dp), warm-started from the last converged one. Not the fixed-point of the
        free rig: the contacts make the tip's response to the field's change along its path
        strong enough that those passes converge slowly (ratio ~0.4 measured).
        """
        res = obstacle_model.solve_with_obstacles(
            self.rod, self.obstacles, tube_radius=self.cfg.tube_radius, rod_tol=self.cfg.tol,
            warm_start=self._obstacle_warm, **self.loads(field_fn=self._field_fn))
        self.last_obstacle_solve = res
        if res.converged:
            self._obstacle_warm = res
        return res.solution, res.converged, res.contacts

    def step(self, currents) -> Truth:
        """Solve the rig for new coil currents (warm start from the last state)."""
        t0 = time.perf_counter()
        cur = np.asarray(currents, dtype=float)
        if cur.shape != (self.coils.n_coils,) or not np.all(np.isfinite(cur)):
            raise ValueError(f'coil currents must be {self.coils.n_coils} finite values')
        if (self.truth is not None and self.truth.converged
                and np.array_equal(cur, self.truth.currents)):
            # the inputs of a converged solve again (currents; fixtures and rod are fixed): its
            # state is the equilibrium, and solving again would only move it within tolerance
            return self.truth
        self.currents = cur
        c = self.cfg
        # B and G at the magnet depend on where the solved tip is: fixed-point on the tip position
        # (each rod solve with B, G held constant converges quadratically; the field changes by
        # G·Δp between passes, so two or three passes reach the tolerance)
        tip = self._truth_centre if self.truth is not None else self._rest_centre
        ok = False
        contacts = ()
        if self.obstacles:
            sol, ok, contacts = self._solve_obstacles()
            if ok:
                tip = self._centre(sol)
        else:
            for _ in range(c.field_passes):     # tip: the magnet's centre
                Bb, Gb = self._field_fn(tip[None])
                magnet = rod_model.TipMagnet(c.dipole_moment, field=Bb[0], gradient=Gb[0],
                                             offset=0.5 * c.magnet_length,
                                             direction=c.dipole_direction)
                sol = rod_model.solve(self.rod, fixtures=self.fixtures, magnet=magnet,
                                      tip_mass=c.magnet_mass,
                                      gravity=self.g_base, steps=c.steps,
                                      initial_guess=self._guess, tol=c.tol)
                ok = bool(sol.converged[0])
                if not ok:
                    break
                self._guess = sol
                centre = self._centre(sol)
                moved = np.linalg.norm(centre - tip)
                tip = centre
                if moved < c.tip_tolerance:
                    break
            else:
                ok = False
        if ok:
            self._guess = sol
        self._truth_centre = tip
        # the tube along its whole length: the solved flexible rod, then straight through the
        # magnet
        s = np.linspace(0, c.length, c.shape_points)
        on_rod = s <= self.flex_length
        end, R_end = sol.tip_position[0], sol.tip_rotation[0]
        shape = np.empty((len(s), 3))
        shape[on_rod] = sol.sample(s[on_rod])[0]
        shape[~on_rod] = end + (s[~on_rod] - self.flex_length)[:, None] * R_end[:, 0]
        idx = np.clip(np.searchsorted(sol.s, s), 0, len(sol.s) - 1)
        frames = sol.rotations[0][idx]
        frames[~on_rod] = R_end
        Bw, Gw = self.field_at(self._centre(sol))
        self.truth = Truth(currents=cur.copy(), shape=shape, frames=frames,
                           tip_position=end + c.magnet_length * R_end[:, 0], tip_rotation=R_end,
                           contact_forces=sol.fixture_forces[0], field_world=Bw, gradient_world=Gw,
                           tip_force=sol.tip_force[0], tip_moment=sol.tip_moment[0], converged=ok,
                           solve_time=time.perf_counter() - t0,
                           obstacle_contacts=tuple(contacts) if ok else ())
        return self.truth
