"""Modal reduced-order model, Eq. 8-10, in the rotating frame of Eq. 4.

Mass-normalised modes give M~ = I, K~ = diag(omega_i^2), D~ = diag(2 zeta_i omega_i) (Sec. 2.1).
With a time-varying top-drive speed Omega(t), theta = Omega t + u gives theta'' = Omega' + u'',
so Eq. 9 gains the inertial load -Phi^T [M] 1 Omega' :

    q'' + D~ q' + K~ q = -phi_bit T_bit - r Omega',      r = Phi^T [M] 1   (shape (m,))

Bit speed is Omega + phi_bit . q'; surface torque (torque in the top element, what a rig measures)
is -k_1 (phi_top . q), with a static (mode-acceleration) correction for the truncated modes.

A lumped rig (:class:`~drillsim_ros.model.config.LumpedRigConfig`) gives the same form from its
chain matrices: all n modes are kept, so the static corrections vanish; phi_top is the mode at the
first inertia and k_1 the top spring. For one inertia, phi = 1/sqrt(J), omega^2 = k/J,
2 zeta omega = c/J and r = sqrt(J). For n > 1 the chain's dashpots are in general not modal
(C is not proportional); the ROM keeps the diagonal of Phi^T C Phi (stated in ``damping_note``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg

from .config import LumpedRigConfig, StringConfig
from .fe import FEModel, assemble, normal_modes

__all__ = ["ReducedOrderModel", "build_lumped_rom", "build_rom"]


@dataclass(frozen=True)
class ReducedOrderModel:
    """Diagonal modal model (arrays of shape (m,), SI units).

    stiffness: omega_i^2 [1/s^2]; damping: 2 zeta_i omega_i [1/s]; phi_bit, phi_top: mode
    amplitudes at the bit and at the first free node [rad per modal unit]; rigid_load: r = Phi^T M 1;
    surface_static_t, surface_static_w: truncation corrections of the top-element twist per unit
    bit torque [rad/(N m)] and per unit top-drive acceleration [rad s^2/rad].
    """

    natural_frequencies_rad_s: np.ndarray
    damping_ratios: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    phi_bit: np.ndarray
    phi_top: np.ndarray
    rigid_load: np.ndarray
    top_element_stiffness: float
    surface_static_t: float
    surface_static_w: float
    total_inertia_kg_m2: float
    damping_note: str = ""

    @property
    def n_modes(self) -> int:
        return self.stiffness.shape[0]

    @property
    def natural_frequencies_hz(self) -> np.ndarray:
        return self.natural_frequencies_rad_s / (2.0 * np.pi)

    def initial_modal_velocity(self, omega_top_rad_s: float | np.ndarray) -> np.ndarray:
        """Eq. 10: q'(0) = -Omega M~^-1 Phi^T M 1 (string at rest, top drive at Omega).

        Returns shape (m,) for a scalar Omega, (P, m) for an array of shape (P,).
        """
        return -np.multiply.outer(np.asarray(omega_top_rad_s, float), self.rigid_load)

    def surface_torque(self, q: np.ndarray, bit_torque: np.ndarray | float,
                       top_accel: np.ndarray | float = 0.0) -> np.ndarray:
        """Torque in the top element [N m], shape of q without its last axis."""
        twist = q @ self.phi_top - self.surface_static_t * np.asarray(bit_torque) \
            - self.surface_static_w * np.asarray(top_accel)
        return -self.top_element_stiffness * twist


def build_lumped_rom(cfg: LumpedRigConfig) -> ReducedOrderModel:
    """Modal model of a lumped chain (all modes): M u'' + C u' + K u = -M 1 Omega' - e_bit T."""
    mass, damp, stiff = cfg.matrices()
    lam, phi = scipy.linalg.eigh(stiff, mass)            # mass-normalised: Phi^T M Phi = I
    phi = phi * np.where(phi[-1] < 0.0, -1.0, 1.0)       # bit entry positive (convention)
    omega = np.sqrt(lam)
    modal_c = phi.T @ damp @ phi
    d = np.diag(modal_c).copy()
    off = modal_c - np.diag(d)
    note = ""
    rel = float(np.max(np.abs(off)) / max(float(np.max(np.abs(d))), 1e-300)) if cfg.n_dof > 1 else 0.0
    if rel > 1e-9:
        note = (f"non-proportional damping: off-diagonal modal damping dropped "
                f"(max |off-diagonal| / max diagonal = {rel:.3g})")
    ones = np.ones(cfg.n_dof)
    rigid = phi.T @ mass @ ones
    kinv = np.linalg.inv(stiff)
    static_t = kinv[0, -1] - np.sum(phi[0] * phi[-1] / omega**2)          # 0 up to round-off
    static_w = (kinv @ mass @ ones)[0] - np.sum(phi[0] * rigid / omega**2)  # 0 up to round-off
    return ReducedOrderModel(
        natural_frequencies_rad_s=omega, damping_ratios=d / (2.0 * omega), stiffness=omega**2,
        damping=d, phi_bit=phi[-1].copy(), phi_top=phi[0].copy(), rigid_load=rigid,
        top_element_stiffness=float(cfg.stiffnesses_nm_rad[0]),
        surface_static_t=float(static_t), surface_static_w=float(static_w),
        total_inertia_kg_m2=cfg.total_inertia_kg_m2, damping_note=note)


def build_rom(cfg: StringConfig | LumpedRigConfig, n_modes: int | None = None,
              fe: FEModel | None = None) -> ReducedOrderModel:
    """Project the FE model of ``cfg`` on its first ``n_modes`` (default ``cfg.rom_modes``) modes.

    A :class:`LumpedRigConfig` keeps all its modes (``n_modes`` must be None or n_dof).
    """
    if isinstance(cfg, LumpedRigConfig):
        if n_modes not in (None, cfg.n_dof):
            raise ValueError(f"a lumped rig keeps all its {cfg.n_dof} mode(s), got n_modes={n_modes}")
        return build_lumped_rom(cfg)
    fe = fe or assemble(cfg)
    m = int(n_modes or cfg.rom_modes)
    if not 1 <= m <= fe.n_dof:
        raise ValueError(f"n_modes must be in [1, {fe.n_dof}], got {m}")
    omega, phi = normal_modes(fe, m)
    zeta = np.array([cfg.damping_ratio(i) for i in range(m)])
    ones = np.ones(fe.n_dof)
    rigid = phi.T @ fe.mass @ ones
    # Mode-acceleration correction of the top-element twist: exact static response minus the
    # part the m retained modes already carry. K^-1 applied to a unit bit torque and to M 1.
    kinv_bit = np.linalg.solve(fe.stiffness, np.eye(fe.n_dof)[-1])
    kinv_rigid = np.linalg.solve(fe.stiffness, fe.mass @ ones)
    static_t = kinv_bit[0] - np.sum(phi[0] * phi[-1] / omega**2)
    static_w = kinv_rigid[0] - np.sum(phi[0] * rigid / omega**2)
    return ReducedOrderModel(
        natural_frequencies_rad_s=omega, damping_ratios=zeta, stiffness=omega**2,
        damping=2.0 * zeta * omega, phi_bit=phi[-1].copy(), phi_top=phi[0].copy(),
        rigid_load=rigid, top_element_stiffness=fe.top_element_stiffness,
        surface_static_t=float(static_t), surface_static_w=float(static_w),
        total_inertia_kg_m2=float(ones @ fe.mass @ ones))
