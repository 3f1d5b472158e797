"""
Kinematics and statics of a chain of PRB segments (Eqs. 1–15), batched over load cases.

Degrees of freedom, base to tip: for every segment and every joint i = 2 … n_links, first η_i
(about the current y axis) then θ_i (about the new z axis), so Θ = [η2, θ2, η3, θ3, η4, θ4] for one
four-link segment (Eq. 9 ordering). Loads act at the segment ends ("load points" P_k, Fig. 2a).

The space Jacobian (Eqs. 9–11) has one column per dof: the revolute twist ζ' = (r_j × a_j ... )
built from the joint's spatial axis a_j and point r_j. Statics (Eq. 14–15): τ = Jᵀ W, which for a
wrench (F, M) at p is τ_j = a_j · (M + (p − r_j) × F); joint j feels the loads distal to it.
"""
from __future__ import annotations

import functools
import itertools
import math
from dataclasses import dataclass

import numpy as np

from prb_estimator.core.model.params import PRBParams
from prb_estimator.core.screw import adjoint, cross, dot, rot_y, rot_z, transform, twist_from_axis


@dataclass
class Kinematics:
    """Forward kinematics of a batch of configurations (leading dimension B)."""

    joints: np.ndarray      # (B, n_pts, 3): r1 … of every segment (segment ends shared once)
    axes: np.ndarray        # (B, n_dof, 3): spatial joint axes a_j
    origins: np.ndarray     # (B, n_dof, 3): joint points r_j
    load_points: np.ndarray  # (B, n_seg, 3): segment ends P_k (the last one is the tip)
    load_frames: np.ndarray  # (B, n_seg, 3, 3): orientation at each segment end
    link_frames: np.ndarray  # (B, n_links_total, 3, 3): orientation of every link

    @property
    def tip(self) -> np.ndarray:
        return self.load_points[:, -1]

    @property
    def tip_frame(self) -> np.ndarray:
        return self.load_frames[:, -1]


class Chain:
    """Segments of lengths L_k in series, each a PRB with the same dimensionless parameters."""

    def __init__(self, params: PRBParams, segment_lengths, EI: float,
                 base_position=(0.0, 0.0, 0.0), base_rotation=None):
        L = np.atleast_1d(np.asarray(segment_lengths, dtype=float))
        if L.ndim != 1 or L.size == 0 or not np.all(np.isfinite(L)) or np.any(L <= 0):
            raise ValueError(f'segment lengths must be positive, got {L.tolist()}')
        if not (np.isfinite(EI) and EI > 0):
            raise ValueError(f'flexural rigidity EI must be positive, got {EI}')
        self.params, self.EI = params, float(EI)
        self.segment_lengths = L
        self.n_seg = L.size
        nl = params.n_links
        self.n_joints_per_seg = nl - 1
        self.n_dof = 2 * self.n_seg * (nl - 1)
        # (n_seg, n_links), Eq. 16
        self.link_lengths = (np.asarray(params.gamma)[None, :] * L[:, None])
        k = np.empty((self.n_seg, nl - 1, 2))
        k[:, :, 0] = np.asarray(params.k_eta)[None, :] * (EI / L[:, None])    # Eq. 17
        k[:, :, 1] = np.asarray(params.k_theta)[None, :] * (EI / L[:, None])  # Eq. 18
        self.stiffness = k.reshape(-1)  # (n_dof,)
        # D[j, k] = 1 when dof j lies proximal to load point k (Eq. 15's block-triangular form)
        seg_of_dof = np.repeat(np.arange(self.n_seg), 2 * (nl - 1))
        self.distal = (seg_of_dof[:, None] <= np.arange(self.n_seg)[None, :]).astype(float)
        self.base_position = np.asarray(base_position, dtype=float)
        self.base_rotation = (
            np.eye(3) if base_rotation is None else np.asarray(base_rotation, dtype=float)
        )
        self.total_length = float(L.sum())
        self.tril = np.tril(np.ones((self.n_dof, self.n_dof)), -1)
        self.triu = 1.0 - self.tril
        self._index()
        Rb = self.base_rotation
        self._base_cols = tuple(tuple(float(v) for v in Rb[:, c]) for c in range(3))
        self._base_pos = tuple(float(v) for v in self.base_position)
        self.joint_of_link_list = [int(j) for j in self.joint_of_link]
        self.link_len_list = [float(v) for v in self.link_len]
        self.seg_of_dof = np.repeat(np.arange(self.n_seg), 2 * (nl - 1)).tolist()

    # -- kinematics ---------------------------------------------------------------------------
    def _index(self):
        """Global link / joint bookkeeping (computed once)."""
        nl = self.params.n_links
        self.link_len = self.link_lengths.reshape(-1)                      # (NL,)
        self.joint_of_link = np.array([-1 if i == 0 else k * (nl - 1) + i - 1
                                       for k in range(self.n_seg) for i in range(nl)])
        # link proximal to joint j
        self.link_before_joint = np.flatnonzero(self.joint_of_link >= 0) - 1
        # joint j sits at r_(link start)
        self.point_of_joint = self.link_before_joint + 1
        # segment ends in `joints`
        self.load_point_index = np.arange(1, self.n_seg + 1) * nl

    def forward_kinematics(self, theta: np.ndarray) -> Kinematics:
        """Return joint points and axes for Θ (B, n_dof) (Eqs. 1–2, R = R_y(η) R_z(θ) a joint)."""
        theta = np.atleast_2d(np.asarray(theta, dtype=float))
        B = theta.shape[0]
        c, s = np.cos(theta), np.sin(theta)
        ce, se, ct, st = c[:, 0::2], s[:, 0::2], c[:, 1::2], s[:, 1::2]    # (B, n_joints)
        z = np.zeros_like(ce)
        # joint rotation R_y(η) R_z(θ) (Eq. 1, row 2 corrected to (s_θ, c_θ, 0))
        G = np.stack([ce * ct, -ce * st, se, st, ct, z, -se * ct, se * st, ce], -1).reshape(
            B, -1, 3, 3
        )
        frames = np.empty((B, self.link_len.size, 3, 3))
        R = np.broadcast_to(self.base_rotation, (B, 3, 3))
        for li, j in enumerate(self.joint_of_link):
            if j >= 0:
                R = R @ G[:, j]
            frames[:, li] = R
        before = frames[:, self.link_before_joint]                           # (B, nj, 3, 3)
        # ω_η = current y (Eq. 5)
        a_eta = before[..., :, 1]
        # z after η (Eq. 6)
        a_theta = before[..., :, 0] * se[..., None] + before[..., :, 2] * ce[..., None]
        axes = np.stack([a_eta, a_theta], 2).reshape(B, -1, 3)
        pts = np.empty((B, self.link_len.size + 1, 3))
        pts[:, 0] = self.base_position
        # walk each link
        np.cumsum(frames[..., :, 0] * self.link_len[:, None], axis=1, out=pts[:, 1:])
        pts[:, 1:] += self.base_position
        origins = np.repeat(pts[:, self.point_of_joint], 2, axis=1)
        return Kinematics(
            joints=pts,
            axes=axes,
            origins=origins,
            load_points=pts[:, self.load_point_index],
            load_frames=frames[:, self.load_point_index - 1],
            link_frames=frames,
        )

    def forward_kinematics_floats(self, theta):
        """
        Return the forward kinematics of one configuration in plain floats.

        The live estimator's hot path, where numpy's per-call overhead dominates: joint points,
        axes, axis points and link frames (x, y, z columns) as Python lists.
        """
        cs = [(math.cos(v), math.sin(v)) for v in theta]
        x, y, z = self._base_cols
        px, py, pz = self._base_pos
        pts, axes, origins, frames = [(px, py, pz)], [], [], []
        for j, ln in zip(self.joint_of_link_list, self.link_len_list):
            if j >= 0:
                ce, se = cs[2 * j]
                ct, st = cs[2 * j + 1]
                axes.append(y)                                                 # ω_η (Eq. 5)
                x1 = (ce * x[0] - se * z[0], ce * x[1] - se * z[1], ce * x[2] - se * z[2])
                z = (se * x[0] + ce * z[0], se * x[1] + ce * z[1], se * x[2] + ce * z[2])
                axes.append(z)                                                 # ω_θ (Eq. 6)
                origins += [(px, py, pz), (px, py, pz)]
                x, y = ((ct * x1[0] + st * y[0], ct * x1[1] + st * y[1], ct * x1[2] + st * y[2]),
                        (ct * y[0] - st * x1[0], ct * y[1] - st * x1[1], ct * y[2] - st * x1[2]))
            frames.append((x, y, z))
            px, py, pz = px + ln * x[0], py + ln * x[1], pz + ln * x[2]
            pts.append((px, py, pz))
        return pts, axes, origins, frames

    def kinematics_from_floats(self, pts, axes, origins, frames) -> Kinematics:
        # fromiter: no nested-list probing
        flat = itertools.chain.from_iterable
        F = (
            np.fromiter(flat(flat(frames)), float, 9 * len(frames))
            .reshape(1, -1, 3, 3)
            .transpose(0, 1, 3, 2)
        )
        P = np.fromiter(flat(pts), float, 3 * len(pts)).reshape(1, -1, 3)    # (F: columns x, y, z)
        return Kinematics(
            joints=P,
            axes=np.fromiter(flat(axes), float, 3 * len(axes)).reshape(1, -1, 3),
            origins=np.fromiter(flat(origins), float, 3 * len(origins)).reshape(1, -1, 3),
            load_points=P[:, self.load_point_index],
            load_frames=F[:, self.load_point_index - 1],
            link_frames=F,
        )

    def kinematics_of_arrays(self, pts, frames, axes, origins) -> Kinematics:
        """Return the Kinematics (a batch of one) of one configuration's arrays (the kernels')."""
        lp = self.load_point_index
        return Kinematics(joints=pts[None], axes=axes[None], origins=origins[None],
                          load_points=pts[lp][None], load_frames=frames[lp - 1][None],
                          link_frames=frames[None])

    def forward_kinematics_one(self, theta) -> Kinematics:
        """
        Return :meth:`forward_kinematics` of one configuration, a batch of one.

        Computed by :meth:`forward_kinematics_floats` (same results).
        """
        return self.kinematics_from_floats(
            *self.forward_kinematics_floats([float(v) for v in theta])
        )

    def joint_torques_only(self, kin: Kinematics, F: np.ndarray, M: np.ndarray) -> np.ndarray:
        """Return τ of :meth:`joint_torques` without its derivative (B, n_dof)."""
        D = self.distal
        Fo = D @ F
        Mo = D @ (M + cross(kin.load_points, F))
        return dot(kin.axes, Mo - cross(kin.origins, Fo))

    def space_jacobian(self, kin: Kinematics) -> np.ndarray:
        """Columns ζ'_j = (r_j × a_j, a_j) (B, 6, n_dof): the space Jacobian of Eqs. (9)–(11)."""
        return np.swapaxes(twist_from_axis(kin.origins, kin.axes), 1, 2)

    def space_jacobian_adjoint(self, theta: np.ndarray) -> np.ndarray:
        """
        Return the same Jacobian built literally as in Eqs. (10)–(11).

        Each local twist (Eqs. 7–8) mapped by the adjoint of the product of the preceding
        transforms. One configuration; used to check :meth:`space_jacobian`.
        """
        theta = np.asarray(theta, dtype=float).ravel()
        nl = self.params.n_links
        T = transform(self.base_rotation, self.base_position)
        cols, j = [], 0
        zeta_eta, zeta_theta = np.array([0, 0, 0, 0, 1.0, 0]), np.array([0, 0, 0, 0, 0, 1.0])
        for k in range(self.n_seg):
            for i in range(nl):
                if i > 0:
                    cols.append(adjoint(T) @ zeta_eta)                   # Eq. (10)
                    T = T @ transform(rot_y(theta[j]), np.zeros(3))
                    cols.append(adjoint(T) @ zeta_theta)                 # Eq. (11)
                    T = T @ transform(rot_z(theta[j + 1]), np.zeros(3))
                    j += 2
                T = T @ transform(np.eye(3), [self.link_lengths[k, i], 0, 0])
        return np.stack(cols, axis=1)

    # -- statics --------------------------------------------------------------------------------
    def joint_torques(self, kin: Kinematics, F: np.ndarray, M: np.ndarray):
        """
        Return τ = Jᵀ W for forces F and moments M (B, n_seg, 3) at the load points (Eqs. 13–15).

        With the distal sums Fo_j = Σ_k D_jk F_k, Mo_j = Σ_k D_jk (M_k + P_k × F_k) (the spatial
        wrench of Eq. 13, summed as in Eq. 15) and S_j = Σ_k D_jk P_k F_kᵀ:
          τ_j = a_j · (Mo_j − r_j × Fo_j).
        Returns τ (B, n_dof) and dτ/dΘ (B, n_dof, n_dof) for loads fixed in space:
          i ≥ j: ∂τ_j/∂Θ_i = a_j · U_i, U_i = Σ_k D_ik (a_i × (P_k − r_i)) × F_k (the loads move);
          i < j: ∂τ_j/∂Θ_i = a_i · (a_j × M_j + V_j), V_j = Σ_k D_jk (P_k − r_j) × (F_k × a_j)
                 (a_j and the lever arms turn with joint i).
        """
        return self._torques(kin.axes, kin.origins, kin.load_points, self.distal, F, M)

    @functools.cached_property
    def point_distal(self) -> np.ndarray:
        """D[j, p] = 1 when dof j lies proximal to joint point p (n_dof, n_pts)."""
        npt = self.link_len.size + 1
        return (np.arange(npt)[None, :] > np.repeat(self.point_of_joint, 2)[:, None]).astype(float)

    def point_torques(self, kin: Kinematics, W: np.ndarray):
        """
        Return τ and dτ/dΘ of :meth:`joint_torques` for forces W fixed at the joint points.

        W is (n_pts, 3) or (B, n_pts, 3) (the tube's weight; no moments): the same statics
        (Eq. 13–15) with the joint points as load points.
        """
        P = kin.joints
        W = np.broadcast_to(np.asarray(W, dtype=float), P.shape)
        return self._torques(kin.axes, kin.origins, P, self.point_distal, W, np.zeros_like(W))

    def _torques(self, A, Q, P, D, F, M):
        Fo = D @ F                                                           # (B, n, 3)
        Mo = D @ (M + cross(P, F))
        S = (D @ (P[..., :, None] * F[..., None, :]).reshape(P.shape[0], -1, 9)).reshape(
            Fo.shape + (3,)
        )
        trS = S[..., 0, 0] + S[..., 1, 1] + S[..., 2, 2]
        Mj = Mo - cross(Q, Fo)                                               # moment about r_j
        tau = dot(A, Mj)
        aF = dot(A, Fo)[..., None]
        QF = dot(Q, Fo)[..., None]
        aQ = dot(A, Q)[..., None]
        SA = np.einsum('bnkl,bnl->bnk', S, A)                                # Σ P_k (F_k · a)
        StA = np.einsum('bnlk,bnl->bnk', S, A)                               # Σ F_k (P_k · a)
        U = SA - Q * aF - A * (trS[..., None] - QF)
        V = StA - A * trS[..., None] - Fo * aQ + A * QF
        W = cross(A, Mj) + V
        dtau = (W @ np.swapaxes(A, 1, 2)) * self.tril + (A @ np.swapaxes(U, 1, 2)) * self.triu
        return tau, dtau
