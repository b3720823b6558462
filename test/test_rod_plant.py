"""The Cosserat-rod plant against independent truths: CC FK (gravity off), cantilever theory (gravity on).

One compiled rod per configuration (module-scoped): PyElastica's first step compiles with numba
(NUMBA_CACHE_DIR keeps it for the next run).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cbha_kinematics.geometry import ManipulatorGeometry
from cbha_kinematics.kinematics import tip_transform
from cbha_kinematics.pneumatics import PneumaticDriver, PneumaticsConfig
from cbha_kinematics.rod_plant import (
    RodDivergedError,
    RodPlant,
    RodPlantConfig,
    rest_strains,
    rod_section,
)

GEOMETRY = ManipulatorGeometry()
TUBE_K = PneumaticDriver(PneumaticsConfig()).static.stiffness  # the pneumatic model's wall stiffness


def plant(**overrides: float) -> RodPlant:
    config = RodPlantConfig(**overrides).with_tube_stiffness(TUBE_K)
    return RodPlant(config, GEOMETRY, GEOMETRY.home_lengths())


@pytest.fixture(scope="module")
def weightless() -> RodPlant:
    return plant(gravity_m_s2=0.0, damping_ratio=1.0)


def test_rest_strains_invert_the_fibre_lengths() -> None:
    """l_j = L0·λ + r(θ1 sin φ_j − θ2 cos φ_j) reproduces the tube lengths from (λ, θ) (hand-derived)."""
    rng = np.random.default_rng(3)
    lengths = rng.uniform(GEOMETRY.lower, GEOMETRY.upper)
    L0, r = 0.1075, 0.0309
    stretch, theta = rest_strains(lengths, GEOMETRY, L0)
    phi = np.array([0.0, 2 * math.pi / 3, 4 * math.pi / 3])
    for seg in range(2):
        rebuilt = L0 * stretch[seg] + r * (theta[seg, 0] * np.sin(phi) - theta[seg, 1] * np.cos(phi))
        np.testing.assert_allclose(rebuilt, lengths[3 * seg:3 * seg + 3], atol=1e-15)


@pytest.mark.slow
def test_weightless_rod_settles_on_the_constant_curvature_fk(weightless: RodPlant) -> None:
    """Gravity off: from each previous shape, the rod's own dynamics settle on FK of the lengths (< 0.5 mm).

    200 random configurations in sequence, so each shape is reached by PyElastica's mechanics, not placed.
    """
    rng = np.random.default_rng(2026)
    errors, tilt_errors = [], []
    for _ in range(200):
        lengths = rng.uniform(GEOMETRY.lower, GEOMETRY.upper)
        weightless.set_lengths(lengths)
        weightless.settle(max_time_s=1.0, speed_tol_m_s=1e-3)
        position, rotation = weightless.tip_pose_base()
        H = tip_transform(lengths, GEOMETRY)
        errors.append(np.linalg.norm(position - H[:3, 3]))
        tilt_errors.append(math.acos(min(1.0, float(rotation[:, 2] @ H[:3, 2]))))
    assert max(errors) < 0.5e-3, f"max {max(errors) * 1e3:.3f} mm"
    assert max(tilt_errors) < 0.01
    # the configurations really moved the tip around (not one pose 200 times)
    assert np.ptp([tip_transform(rng.uniform(GEOMETRY.lower, GEOMETRY.upper), GEOMETRY)[0, 3]
                   for _ in range(20)]) > 0.05


def test_gravity_sags_the_tip_along_the_mount_as_a_cantilever_does() -> None:
    """Straight arm, mount pitch p: the tip sags along the gravity component normal to the arm, by the
    Euler-Bernoulli cantilever value q·L⁴/(8EI)·sin p (+ shear), and shortens by its axial load."""
    rod = plant(mount_pitch_rad=math.radians(48.0))
    rod.settle(max_time_s=2.0, speed_tol_m_s=1e-5)
    position, _ = rod.tip_pose_base()
    L = 2 * 0.1075
    sec = rod_section(rod.config, 0.0309, 0.1075)
    q = rod.config.segment_mass_kg / 0.1075 * 9.81  # weight per length [N/m]
    pitch = math.radians(48.0)
    bending = q * L**4 / (8 * sec.bending_stiffness_n_m2) * math.sin(pitch)
    # gravity in the base frame is g·(sin p, 0, −cos p): the sag points to +x, none along y
    assert position[0] > 0 and abs(position[1]) < 1e-9
    assert bending * 0.98 < position[0] < bending * 1.15, (position[0], bending)
    # axial: μg·cos p·L²/(2EA); the bent shape adds its foreshortening ∫w'²/2 ds < δ²/L
    axial = q * math.cos(pitch) * L**2 / (2 * sec.axial_stiffness_n)
    assert axial < L - position[2] < axial + position[0] ** 2 / L
    # in the world frame the sag is downward
    straight_tip_world = rod.mount @ np.array([0.0, 0.0, L])
    assert rod.tip_position_world()[2] < straight_tip_world[2] - 0.5 * bending


def test_vertical_mount_only_shortens() -> None:
    rod = plant(mount_pitch_rad=0.0)
    rod.settle(max_time_s=1.0, speed_tol_m_s=1e-5)
    position, _ = rod.tip_pose_base()
    assert np.all(np.abs(position[:2]) < 1e-9)
    assert 0.0 < 0.215 - position[2] < 1e-3


def test_too_large_a_time_step_diverges_with_a_clear_error() -> None:
    rod = plant(time_step_s=2e-3)
    with pytest.raises(RodDivergedError, match=r"plant\.time_step_s = 0\.002 s; stable below about"):
        rod.advance(0.5)


def test_bad_lengths_and_parameters_are_rejected(weightless: RodPlant) -> None:
    with pytest.raises(ValueError, match="non-finite value at index 2"):
        weightless.set_lengths([0.1, 0.1, float("nan"), 0.1, 0.1, 0.1])
    with pytest.raises(ValueError, match="expected 6 values, got 5"):
        weightless.set_lengths([0.1] * 5)
    with pytest.raises(ValueError, match="elapsed_s"):
        weightless.advance(-1.0)
    with pytest.raises(ValueError, match=r"plant\.time_step_s must be > 0"):
        RodPlantConfig(time_step_s=0.0).validated()
    with pytest.raises(ValueError, match="unknown plant parameter"):
        RodPlantConfig.from_parameters({"youngs": 1.0})


def test_the_plant_imports_nothing_of_the_cc_model() -> None:
    """Independence: rod_plant and tracker never import kinematics or ik (not even inside functions)."""
    import ast
    from pathlib import Path

    import cbha_kinematics

    for module in ("rod_plant.py", "tracker.py"):
        tree = ast.parse((Path(cbha_kinematics.__file__).parent / module).read_text())
        named = {a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names}
        named |= {n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
        assert not {m for m in named if m.split(".")[-1] in ("kinematics", "ik", "ik_loop")}, (module, named)
