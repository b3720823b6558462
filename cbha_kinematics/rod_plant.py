"""Cosserat-rod plant of the CBHA (PyElastica): the arm's true shape under gravity, from the tube lengths.

An independent physics model of the two segments (docs/pneumatics.md, "Cosserat-rod plant"); it shares
nothing with the constant-curvature model of ``kinematics``/``ik`` (it imports neither), so FK and IK can be
checked against it and a controller built on them meets an arm that does not obey them exactly.

Model, all in the world frame (z up, gravity −z, arm base at the origin, rotated by Ry(mount_pitch_rad)):

- one Cosserat rod (PyElastica ``CosseratRod``) of ``segment_count`` segments of reference length L0 each
  (the tubes' mid-range length), ``elements_per_segment`` elements per segment, its base element clamped;
- the tubes are fibres of the rod at radius r, angle φ_j = 120°·(j−1) on its cross-section: a fibre at
  p = r(cos φ, sin φ) of a rod with stretch λ and body-frame curvature κ = (κ1, κ2, 0) has the length
  L0·(λ + r·(κ1 sin φ − κ2 cos φ)); inverting that for the three tube lengths l_j of a segment gives the
  segment's **rest** stretch and curvature (the tubes actuate the rod through its rest strains):
  λ = mean(l)/L0, θ1 = κ1·L0 = 2/(3r)·Σ l_j sin φ_j, θ2 = κ2·L0 = −2/(3r)·Σ l_j cos φ_j;
- stiffness from the tubes as parallel springs of stiffness k (the pneumatic static model's wall stiffness):
  EA = 3·k·L0, EI = Σ_j k·L0·(r sin φ_j)² = 1.5·k·L0·r², i.e. a solid section of radius r·√2 with
  E = EA/(π·2r²); shear modulus E/(2(1 + ν)); uniform mass per segment;
- damping: PyElastica's analytical linear damper with the constant 2·ζ·ω1 (ω1: first cantilever mode
  1.875²·√(EI/(μL⁴)) of the whole arm, ζ = ``damping_ratio``);
- discretisation: the clamp holds the first element at half an element's rotation of the first segment's
  rest curvature and the junction's rest curvature composes half an element of each segment, so the
  nodes of the unloaded rod lie exactly on the constant-curvature arcs (the chord of an arc element has
  the direction of the arc's tangent at its midpoint).

The plant reports the tip (last node; orientation = last element turned by half an element) in the arm
base frame, i.e. as a tracker registered to the base plate would see it. Explicit time stepping
(PositionVerlet) at ``time_step_s``; a step too large diverges and raises ``RodDivergedError``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, fields, replace
from typing import Any, cast

import numpy as np

from cbha_kinematics.geometry import (
    TUBE_ANGLES_RAD,
    TUBES_PER_SEGMENT,
    Floats,
    ManipulatorGeometry,
    finite_array,
)

ROBOTINO_XT_MOUNT_PITCH_RAD = math.radians(48.0)
FIRST_CANTILEVER_MODE = 1.875104068711961  # root of 1 + cos(x)·cosh(x) = 0


class RodDivergedError(RuntimeError):
    """The explicit rod integration blew up (time step above the stability limit, or absurd input)."""


@dataclass(frozen=True)
class RodPlantConfig:
    """The rod's physical and numerical parameters (driver_node ``plant.*``; docs/pneumatics.md)."""

    elements_per_segment: int = 10
    time_step_s: float = 2.0e-4
    segment_mass_kg: float = 0.3
    tube_stiffness_n_per_m: float = 0.0  # 0: the pneumatic static model's wall stiffness k
    poisson_ratio: float = 0.5
    damping_ratio: float = 0.5
    gravity_m_s2: float = 9.81
    mount_pitch_rad: float = ROBOTINO_XT_MOUNT_PITCH_RAD
    actuation_interval_s: float = 1.0e-3

    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> RodPlantConfig:
        """From the ``plant.*`` keys without the prefix (unknown keys: ValueError)."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(params) - names)
        if unknown:
            raise ValueError(f"unknown plant parameter(s): {', '.join(unknown)}")
        kwargs: dict[str, Any] = {k: (int(v) if k == "elements_per_segment" else float(v))
                                  for k, v in params.items()}  # fmt: skip
        return cls(**kwargs).validated()

    def validated(self) -> RodPlantConfig:
        """Self, or ValueError naming the bad value."""
        for f in fields(self):
            value = getattr(self, f.name)
            if not math.isfinite(value):
                raise ValueError(f"plant.{f.name} is not finite ({value})")
        if self.elements_per_segment < 2:
            raise ValueError(f"plant.elements_per_segment must be >= 2, got {self.elements_per_segment}")
        for name in ("time_step_s", "segment_mass_kg", "actuation_interval_s"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"plant.{name} must be > 0, got {getattr(self, name)}")
        for name in ("tube_stiffness_n_per_m", "damping_ratio", "gravity_m_s2"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"plant.{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.poisson_ratio < 0.5 + 1e-12:
            raise ValueError(f"plant.poisson_ratio must be in [0, 0.5], got {self.poisson_ratio}")
        return self

    def with_tube_stiffness(self, default_n_per_m: float) -> RodPlantConfig:
        """Self with ``tube_stiffness_n_per_m`` = ``default_n_per_m`` where it is 0 (automatic)."""
        if self.tube_stiffness_n_per_m > 0.0:
            return self
        return replace(self, tube_stiffness_n_per_m=float(default_n_per_m))


@dataclass(frozen=True)
class RodSection:
    """Derived section properties of one segment (SI): the numbers docs/pneumatics.md tabulates."""

    axial_stiffness_n: float  # EA
    bending_stiffness_n_m2: float  # EI
    equivalent_radius_m: float
    youngs_modulus_pa: float
    density_kg_m3: float


def rod_section(config: RodPlantConfig, tube_circle_radius_m: float, reference_length_m: float) -> RodSection:
    """EA = 3kL0, EI = 1.5kL0r², equivalent solid radius r√2 (module docstring)."""
    k = config.tube_stiffness_n_per_m
    if k <= 0.0:
        raise ValueError("plant.tube_stiffness_n_per_m must be resolved (> 0) before building the rod")
    ea_n = TUBES_PER_SEGMENT * k * reference_length_m
    ei = sum(k * reference_length_m * (tube_circle_radius_m * math.sin(a)) ** 2 for a in TUBE_ANGLES_RAD)
    radius = math.sqrt(4.0 * ei / ea_n)  # I/A = ρ²/4 for a solid circle
    area = math.pi * radius**2
    return RodSection(ea_n, ei, radius, ea_n / area, config.segment_mass_kg / (area * reference_length_m))


def rest_strains(lengths: np.ndarray, geometry: ManipulatorGeometry, reference_length_m: float
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Tube lengths [m] -> per segment stretch λ (n,) and body-frame bend angles (θ1, θ2) (n, 2) [rad].

    The tubes as fibres of the rod (module docstring): l_j = L0·λ + r·(θ1 sin φ_j − θ2 cos φ_j).
    """
    per_segment = lengths.reshape(geometry.segment_count, TUBES_PER_SEGMENT)
    sin_phi = np.sin(TUBE_ANGLES_RAD)
    cos_phi = np.cos(TUBE_ANGLES_RAD)
    radii = np.asarray(geometry.tube_circle_radius_m)
    stretch = per_segment.mean(axis=1) / reference_length_m
    theta1 = 2.0 / (3.0 * radii) * (per_segment @ sin_phi)
    theta2 = -2.0 / (3.0 * radii) * (per_segment @ cos_phi)
    return stretch, np.stack([theta1, theta2], axis=1)


class RodPlant:
    """The Cosserat rod, actuated by tube lengths, stepped in simulated time (module docstring)."""

    def __init__(self, config: RodPlantConfig, geometry: ManipulatorGeometry,
                 initial_lengths: Sequence[float] | np.ndarray) -> None:
        import elastica as ea  # lazily: the lumped plant and the rest of the suite never pay its import

        self.config = config.validated()
        self.geometry = geometry
        self.n_per_segment = config.elements_per_segment
        self.segment_count = geometry.segment_count
        n = self.n_per_segment * self.segment_count
        self.reference_length_m = float(np.mean(geometry.home_lengths()))
        self.mount = geometry.replace(mount_pitch_rad=config.mount_pitch_rad, mount_offset_m=(0.0, 0.0, 0.0)
                                      ).mount_rotation
        radii = cast(Floats, geometry.tube_circle_radius_m)
        sections = [rod_section(config, r, self.reference_length_m) for r in radii]
        s0 = sections[0]

        class _Simulator(ea.BaseSystemCollection, ea.Constraints, ea.Forcing, ea.Damping):
            pass

        self._sim = _Simulator()
        self.rod = ea.CosseratRod.straight_rod(
            n, np.zeros(3), self.mount[:, 2].copy(), self.mount[:, 0].copy(),
            self.reference_length_m * self.segment_count, s0.equivalent_radius_m, s0.density_kg_m3,
            youngs_modulus=s0.youngs_modulus_pa,
            shear_modulus=s0.youngs_modulus_pa / (2.0 * (1.0 + config.poisson_ratio)))
        # Segments of another tube radius: their bending stiffness scales with r² (EA does not change).
        for i, sec in enumerate(sections[1:], start=1):
            scale = sec.bending_stiffness_n_m2 / s0.bending_stiffness_n_m2
            self.rod.bend_matrix[:2, :2, i * self.n_per_segment:] *= scale
        self._sim.append(self.rod)
        self._base_directors = self.rod.director_collection[..., :1].copy()
        self._sim.constrain(self.rod).using(_actuated_clamp(), constrained_position_idx=(0,),
                                            constrained_director_idx=(0,),
                                            base_directors=self._base_directors)
        if config.gravity_m_s2 > 0.0:
            self._sim.add_forcing_to(self.rod).using(ea.GravityForces,
                                                     acc_gravity=np.array([0.0, 0.0, -config.gravity_m_s2]))
        length = self.reference_length_m * self.segment_count
        mass_per_length = config.segment_mass_kg / self.reference_length_m
        omega1 = FIRST_CANTILEVER_MODE**2 * math.sqrt(
            s0.bending_stiffness_n_m2 / (mass_per_length * length**4))
        self.first_mode_rad_s = omega1
        self.damping_per_s = 2.0 * config.damping_ratio * omega1
        if self.damping_per_s > 0.0:
            self._sim.dampen(self.rod).using(ea.AnalyticalLinearDamper,
                                             uniform_damping_constant=self.damping_per_s,
                                             time_step=config.time_step_s)
        self._sim.finalize()
        self._stepper = ea.PositionVerlet()
        self.time_s = 0.0
        self._carry_s = 0.0
        self.lengths = np.zeros(geometry.tube_count)
        self._tip_half_turn = np.eye(3)
        self.set_lengths(initial_lengths)
        self._place_at_rest()

    # -- actuation ------------------------------------------------------------------------------------
    def set_lengths(self, lengths: Sequence[float] | np.ndarray) -> None:
        """The tubes' current (rest) lengths [m] -> the rod's rest stretch, rest curvature and base clamp."""
        lengths = finite_array(lengths, self.geometry.tube_count, "plant tube lengths")
        if np.any(lengths <= 0.0):
            raise ValueError(f"plant tube lengths must be > 0 m, got {lengths.tolist()}")
        self.lengths = lengths
        stretch, theta = rest_strains(lengths, self.geometry, self.reference_length_m)
        n = self.n_per_segment
        per_element = np.zeros((self.segment_count, 3))
        per_element[:, :2] = theta / n  # body-frame rotation vector of one element's worth of arc
        rod = self.rod
        rod.rest_sigma[2, :] = np.repeat(stretch, n) - 1.0
        voronoi = rod.rest_voronoi_lengths
        kappa = np.repeat(per_element, n, axis=0)[1:].T.copy()  # node k sits between elements k and k+1
        from scipy.spatial.transform import Rotation  # lazily, as PyElastica (driver_node's start)

        half = [Rotation.from_rotvec(0.5 * w) for w in per_element]
        for i in range(1, self.segment_count):
            kappa[:, i * n - 1] = (half[i - 1] * half[i]).as_rotvec()
        rod.rest_kappa[:] = kappa / voronoi
        base = self.mount @ half[0].as_matrix()
        self._base_directors[..., 0] = base.T
        self._tip_half_turn = half[-1].as_matrix()

    def _place_at_rest(self) -> None:
        """Put the rod in its stress-free shape of the current lengths (nodes on the arcs), at rest."""
        rod = self.rod
        from scipy.spatial.transform import Rotation  # lazily (see set_lengths)

        rotation = self._base_directors[..., 0].T.copy()
        position = np.zeros(3)
        stretch = 1.0 + rod.rest_sigma[2]
        rod.position_collection[:, 0] = position
        for k in range(rod.n_elems):
            rod.director_collection[..., k] = rotation.T
            position = position + rotation[:, 2] * rod.rest_lengths[k] * stretch[k]
            rod.position_collection[:, k + 1] = position
            if k < rod.n_elems - 1:
                turn = Rotation.from_rotvec(rod.rest_kappa[:, k] * rod.rest_voronoi_lengths[k]).as_matrix()
                rotation = rotation @ turn
        rod.velocity_collection[:] = 0.0
        rod.omega_collection[:] = 0.0

    # -- time ----------------------------------------------------------------------------------------
    def advance(self, elapsed_s: float, lengths: Sequence[float] | np.ndarray | None = None) -> int:
        """Step the rod by ``elapsed_s`` of simulated time [s] (remainder carried); returns the step count.

        With ``lengths`` the actuation moves linearly from the current lengths to them over the interval,
        updated every ``actuation_interval_s``. RodDivergedError when the state stops being finite/bounded.
        """
        if not math.isfinite(elapsed_s) or elapsed_s < 0.0:
            raise ValueError(f"elapsed_s must be finite and >= 0, got {elapsed_s}")
        dt = self.config.time_step_s
        self._carry_s += elapsed_s
        steps = int(self._carry_s / dt + 1e-9)
        if steps == 0:
            if lengths is not None:
                self.set_lengths(lengths)
            return 0
        self._carry_s -= steps * dt
        start = self.lengths
        target = None if lengths is None else finite_array(lengths, self.geometry.tube_count,
                                                             "plant tube lengths")
        per_update = max(1, round(self.config.actuation_interval_s / dt))
        done = 0
        while done < steps:
            chunk = min(per_update, steps - done)
            if target is not None:
                self.set_lengths(start + (target - start) * ((done + chunk) / steps))
            for _ in range(chunk):
                self.time_s = float(self._stepper.step(self._sim, self.time_s, dt))
            done += chunk
            self._check_finite()
        return steps

    def settle(self, max_time_s: float = 2.0, speed_tol_m_s: float = 1e-4) -> float:
        """Step with the current lengths until every node is slower than ``speed_tol_m_s``.

        Returns the simulated time used [s] (at most ``max_time_s``)."""
        used = 0.0
        check = 0.01
        while used < max_time_s:
            self.advance(check)
            used += check
            if float(np.max(np.linalg.norm(self.rod.velocity_collection, axis=0))) < speed_tol_m_s:
                break
        return used

    def _check_finite(self) -> None:
        x = self.rod.position_collection
        reach = 3.0 * self.reference_length_m * self.segment_count
        if not np.all(np.isfinite(x)) or float(np.max(np.abs(x))) > reach:
            raise RodDivergedError(
                f"Cosserat rod diverged at t = {self.time_s:.4f} s (plant.time_step_s = "
                f"{self.config.time_step_s:g} s; stable below about {self.stable_time_step_s():.2e} s with "
                f"{self.n_per_segment} elements per segment)")

    def stable_time_step_s(self) -> float:
        """Explicit stability estimate [s]: an element's length over the fastest (axial / rotary) wave speed.

        For this Timoshenko-like rod bending travels as shear and rotary-inertia waves, no faster than the
        axial wave √(EA/μ) (ν ≤ 0.5): dt < ds/√(EA/μ) (PositionVerlet: ω_max·dt < 2, ω_max = 2c/ds).
        """
        rod = self.rod
        ds = float(rod.rest_lengths[0])
        mass_per_length = float(rod.mass[1]) / ds
        return ds / math.sqrt(float(rod.shear_matrix[2, 2, 0]) / mass_per_length)

    # -- outputs -------------------------------------------------------------------------------------
    def tip_position_world(self) -> np.ndarray:
        """Tip (last node) in the world frame [m], (3,)."""
        return self.rod.position_collection[:, -1].copy()

    def tip_pose_base(self) -> tuple[np.ndarray, np.ndarray]:
        """Tip position [m] (3,) and orientation (3, 3) in the arm base frame (world = Ry(pitch)·base)."""
        position = self.mount.T @ self.rod.position_collection[:, -1]
        tip_rotation = self.rod.director_collection[..., -1].T @ self._tip_half_turn
        return position, self.mount.T @ tip_rotation

    def backbone_base(self) -> np.ndarray:
        """All node positions in the arm base frame [m], (n_elements + 1, 3)."""
        return (self.mount.T @ self.rod.position_collection).T


@functools.cache
def _actuated_clamp() -> type:
    """The clamp constraint class (built on first use: PyElastica is imported lazily)."""
    import elastica as ea  # lazily (see RodPlant.__init__)

    class ActuatedClamp(ea.ConstraintBase):
        """The base node fixed at the origin; the first element's directors follow ``base_directors``."""

        def __init__(self, *fixed_values: Any, base_directors: np.ndarray, **kwargs: Any) -> None:
            super().__init__(**kwargs)  # fixed_values: PyElastica passes the initial node/element values
            self.base_directors = base_directors  # (3, 3, 1), updated in place by RodPlant.set_lengths

        def constrain_values(self, system: Any, time: np.float64) -> None:
            system.position_collection[:, 0] = 0.0
            system.director_collection[..., 0] = self.base_directors[..., 0]

        def constrain_rates(self, system: Any, time: np.float64) -> None:
            system.velocity_collection[:, 0] = 0.0
            system.omega_collection[:, 0] = 0.0

    return ActuatedClamp
