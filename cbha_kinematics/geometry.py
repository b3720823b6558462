"""Manipulator geometry (Table 1 of the paper) and the one input check for tube-length arrays.

Tube order everywhere is segment-major ``[l11, l12, l13, l21, l22, l23, ...]``; tube j of a segment sits
at 120°·(j−1) on a circle of radius r in the segment base frame (Fig. 3). SI units (m, rad).

Default tube-circle radius r = 30.9 mm (config/cbha.yaml): Table 1 gives tube volumes 1.52–2.046·10⁵ mm³
over lengths 90–125 mm, so the tube cross-section is ≈ 1660 mm² and the tube diameter ≈ 46 mm; the
tube centres sit one tube radius (23 mm) inside the 107.8/2 = 53.9 mm segment radius: r = 30.9 mm.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from typing import Any, cast

import numpy as np

TUBES_PER_SEGMENT = 3
#: The type of ManipulatorGeometry's per-segment / per-tube fields once ``__post_init__`` has expanded a
#: scalar (``cast(Floats, geometry.tube_circle_radius_m)`` is then exact, not a guess).
Floats = tuple[float, ...]
#: Angular position of tube j (j = 1, 2, 3) in the segment base frame [rad] (Fig. 3: 0°, 120°, 240°).
TUBE_ANGLES_RAD = (0.0, 2.0 * math.pi / 3.0, 4.0 * math.pi / 3.0)


def tube_label(index: int) -> str:
    """'l12' for flat tube index 1 (segment-major, 1-based labels as in the paper)."""
    return f"l{index // TUBES_PER_SEGMENT + 1}{index % TUBES_PER_SEGMENT + 1}"


def _per_item(value: float | Sequence[float], count: int, name: str) -> tuple[float, ...]:
    """A scalar or a sequence of ``count`` finite floats -> tuple of ``count`` floats."""
    if isinstance(value, (int, float, np.floating, np.integer)):
        items = (float(value),) * count
    else:
        items = tuple(float(v) for v in value)
        if len(items) != count:
            raise ValueError(f"{name}: expected 1 or {count} values, got {len(items)}")
    for i, v in enumerate(items):
        if not math.isfinite(v):
            raise ValueError(f"{name}[{i}] is not finite ({v})")
    return items


@dataclass(frozen=True)
class ManipulatorGeometry:
    """n constant-curvature segments of three tubes each (paper Sect. 2.1, Table 1), SI units.

    ``tube_circle_radius_m``: r per segment (scalar or one per segment); ``tube_length_min_m`` /
    ``tube_length_max_m``: scalar or one per tube; ``mount_pitch_rad``: the arm base is rotated by
    Ry(mount_pitch_rad) in the world frame (0 = the arm's own base frame, the paper's frame for eq. 10;
    the Robotino-XT's 48° mount is 0.8378); ``mount_offset_m``: base origin in the world frame;
    ``torsion_free``: True = segment rotation Rz(β)·Ry(κs)·Rz(−β) (physical), False = the printed
    eq. 2, Rz(β)·Ry(κs), kept only to reproduce the paper; ``tube_length_offset_m``: string-sensor zero
    offsets per tube (scalar or one per tube; ``cbha calibrate`` fits them): the model's tube length is the
    reading plus the offset (``model_lengths``), a model length is commanded as itself minus the offset
    (``sensor_lengths``); the limits apply to the readings.
    """

    segment_count: int = 2
    tube_circle_radius_m: tuple[float, ...] | float = 0.0309  # -> (0.0309,) * segment_count
    tube_length_min_m: tuple[float, ...] | float = 0.090
    tube_length_max_m: tuple[float, ...] | float = 0.125
    mount_pitch_rad: float = 0.0
    torsion_free: bool = True
    mount_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    tube_length_offset_m: tuple[float, ...] | float = 0.0
    _lower: np.ndarray = field(init=False, repr=False, compare=False)
    _upper: np.ndarray = field(init=False, repr=False, compare=False)
    _model_lower: np.ndarray = field(init=False, repr=False, compare=False)
    _model_upper: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        n = self.segment_count
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"segment_count must be an integer >= 1, got {n!r}")
        object.__setattr__(self, "segment_count", int(n))
        radii = _per_item(self.tube_circle_radius_m, n, "tube_circle_radius_m")
        for i, r in enumerate(radii):
            if r <= 0.0:
                raise ValueError(f"tube_circle_radius_m[{i}] must be > 0, got {r}")
        count = n * TUBES_PER_SEGMENT
        lo = _per_item(self.tube_length_min_m, count, "tube_length_min_m")
        hi = _per_item(self.tube_length_max_m, count, "tube_length_max_m")
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            if a <= 0.0:
                raise ValueError(f"tube_length_min_m for {tube_label(i)} must be > 0, got {a}")
            if b <= a:
                raise ValueError(f"tube_length_max_m for {tube_label(i)} ({b}) must exceed the minimum ({a})")
        pitch = float(self.mount_pitch_rad)
        if not math.isfinite(pitch):
            raise ValueError(f"mount_pitch_rad is not finite ({pitch})")
        offset = _per_item(self.mount_offset_m, 3, "mount_offset_m")
        length_offsets = _per_item(self.tube_length_offset_m, count, "tube_length_offset_m")
        object.__setattr__(self, "tube_circle_radius_m", radii)
        object.__setattr__(self, "tube_length_min_m", lo)
        object.__setattr__(self, "tube_length_max_m", hi)
        object.__setattr__(self, "mount_pitch_rad", pitch)
        object.__setattr__(self, "mount_offset_m", offset)
        object.__setattr__(self, "tube_length_offset_m", length_offsets)
        object.__setattr__(self, "torsion_free", bool(self.torsion_free))
        lower, upper = np.array(lo), np.array(hi)
        lower.flags.writeable = False
        upper.flags.writeable = False
        object.__setattr__(self, "_lower", lower)
        object.__setattr__(self, "_upper", upper)
        # The limits as model lengths, once (the IK clips to them every cycle).
        model_lower, model_upper = np.array(self.model_lengths(lower)), np.array(self.model_lengths(upper))
        model_lower.flags.writeable = False
        model_upper.flags.writeable = False
        object.__setattr__(self, "_model_lower", model_lower)
        object.__setattr__(self, "_model_upper", model_upper)

    # -- derived ----------------------------------------------------------------------------------------
    @property
    def tube_count(self) -> int:
        """3 tubes per segment."""
        return self.segment_count * TUBES_PER_SEGMENT

    @property
    def lower(self) -> np.ndarray:
        """Lower tube-length limit per tube [m], shape (tube_count,), read-only."""
        return self._lower

    @property
    def upper(self) -> np.ndarray:
        """Upper tube-length limit per tube [m], shape (tube_count,), read-only."""
        return self._upper

    @property
    def mount_rotation(self) -> np.ndarray:
        """Ry(mount_pitch_rad), the rotation of the arm base frame in the world frame (3, 3)."""
        c, s = math.cos(self.mount_pitch_rad), math.sin(self.mount_pitch_rad)
        return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])

    @property
    def base_transform(self) -> np.ndarray:
        """H_1b^w of eq. 3: world <- arm base, (4, 4)."""
        H = np.eye(4)
        H[:3, :3] = self.mount_rotation
        H[:3, 3] = self.mount_offset_m
        return H

    @property
    def has_mount(self) -> bool:
        """True when the base transform is not the identity."""
        return self.mount_pitch_rad != 0.0 or any(self.mount_offset_m)

    @property
    def has_length_offsets(self) -> bool:
        """True when some tube_length_offset_m is not 0 (a calibration overlay is loaded)."""
        return any(cast(Floats, self.tube_length_offset_m))

    @property
    def model_lower(self) -> np.ndarray:
        """The lower limits of the readings as model lengths (lower + offset) [m] (tube_count,): what the IK
        keeps its model-length commands above, so that the readings they mean stay inside the limits;
        read-only."""
        return self._model_lower

    @property
    def model_upper(self) -> np.ndarray:
        """The upper limits of the readings as model lengths (upper + offset) [m] (tube_count,), read-only."""
        return self._model_upper

    def model_lengths(self, readings: np.ndarray) -> np.ndarray:
        """String-sensor readings [m] (..., tube_count) -> the model's tube lengths: reading + offset."""
        return readings + np.asarray(self.tube_length_offset_m) if self.has_length_offsets else readings

    def sensor_lengths(self, model_lengths: np.ndarray) -> np.ndarray:
        """The model's tube lengths [m] -> the readings (commands) that mean them: length − offset."""
        if not self.has_length_offsets:
            return model_lengths
        return model_lengths - np.asarray(self.tube_length_offset_m)

    def home_lengths(self) -> np.ndarray:
        """Mid-range lengths (all tubes equal per segment when the limits are equal: the straight pose)."""
        return 0.5 * (self.lower + self.upper)

    # -- construction -----------------------------------------------------------------------------------
    @classmethod
    def from_parameters(cls, params: Mapping[str, Any]) -> ManipulatorGeometry:
        """From the ``geometry.*`` parameters with the prefix removed (config.subtree(p, 'geometry'))."""
        known = {f.name for f in fields(cls) if f.init}
        unknown = sorted(set(params) - known)
        if unknown:
            raise ValueError(f"unknown geometry parameter(s): {', '.join(unknown)} (known: {sorted(known)})")
        kwargs: dict[str, Any] = {key: tuple(v) if isinstance(v, list) else v for key, v in params.items()}
        return cls(**kwargs)

    @classmethod
    def default(cls, *paths: str) -> ManipulatorGeometry:
        """The geometry of config/cbha.yaml (or of the given params files)."""
        from .config import load_parameters, subtree

        return cls.from_parameters(subtree(load_parameters("ik_node", *paths), "geometry"))

    def replace(self, **changes: Any) -> ManipulatorGeometry:
        """A copy with some fields changed (dataclasses.replace for this class).

        A new ``segment_count`` without new radii or limits keeps their first value for every segment / tube.
        """
        kwargs: dict[str, Any] = {f.name: getattr(self, f.name) for f in fields(self) if f.init}
        if "segment_count" in changes and "tube_circle_radius_m" not in changes:
            kwargs["tube_circle_radius_m"] = cast(Floats, self.tube_circle_radius_m)[0]
        if "segment_count" in changes:
            for key in ("tube_length_min_m", "tube_length_max_m", "tube_length_offset_m"):
                if key not in changes:
                    kwargs[key] = kwargs[key][0]
        kwargs.update(changes)
        return ManipulatorGeometry(**kwargs)


def finite_array(values: Any, expected_size: int, what: str) -> np.ndarray:
    """A 1-D array of ``expected_size`` finite numbers -> float64 array, or ValueError naming ``what``."""
    array = np.asarray(values, dtype=float)
    if array.shape != (expected_size,):
        got = array.size if array.ndim == 1 else f"shape {array.shape}"
        raise ValueError(f"{what}: expected {expected_size} values, got {got}")
    bad = np.flatnonzero(~np.isfinite(array))
    if bad.size:
        raise ValueError(f"{what}: non-finite value at index {int(bad[0])} ({array[bad[0]]})")
    return array


#: The one plausibility rule for tube lengths that come from outside (measurements, length setpoints): the
#: tube limits widened by this margin [m]. Inside it a value is used (a setpoint clamped to the limits and
#: reported, a measurement as read: sensor noise, overshoot); outside it the value is rejected with the
#: reason, never clamped or passed on (a sensor fault, a unit error, a hostile publisher).
PLAUSIBILITY_MARGIN_M = 0.005


def plausible_limits(geometry: ManipulatorGeometry) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) per tube [m]: the range validate_plausible_lengths accepts (limits ± the margin)."""
    return geometry.lower - PLAUSIBILITY_MARGIN_M, geometry.upper + PLAUSIBILITY_MARGIN_M


def validate_plausible_lengths(lengths: Any, geometry: ManipulatorGeometry, *, name: str = "lengths"
                               ) -> np.ndarray:
    """validate_lengths with the limits widened by PLAUSIBILITY_MARGIN_M (the rule every node applies)."""
    return validate_lengths(lengths, geometry, name=name, margin_m=PLAUSIBILITY_MARGIN_M)


def validate_lengths(
    lengths: Any, geometry: ManipulatorGeometry, *, name: str = "lengths", check_limits: bool = True,
    margin_m: float = 0.0,
) -> np.ndarray:
    """Tube lengths [m] -> float64 array (tube_count,), or ValueError naming the input and the tube.

    Checks: count (= 3 per segment), finite, > 0 and, with ``check_limits``, inside the tube limits
    widened by ``margin_m`` on both sides.
    """
    try:
        arr = np.asarray(lengths, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a sequence of numbers ({exc})") from None
    n = geometry.tube_count
    if arr.ndim != 1 or arr.shape[0] != n:
        raise ValueError(
            f"{name}: expected {n} tube lengths ({geometry.segment_count} segments x 3, segment-major "
            f"l11..l{geometry.segment_count}3), got shape {arr.shape}"
        )
    bad = ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise ValueError(f"{name}: {tube_label(i)} (index {i}) is not finite ({arr[i]})")
    nonpos = arr <= 0.0
    if nonpos.any():
        i = int(np.argmax(nonpos))
        raise ValueError(f"{name}: {tube_label(i)} (index {i}) must be > 0 m, got {arr[i]:.6g} m")
    if check_limits:
        lower, upper = geometry.lower - margin_m, geometry.upper + margin_m
        out = (arr < lower) | (arr > upper)
        if out.any():
            i = int(np.argmax(out))
            where = (f"the plausible range [{lower[i] * 1e3:.3f}, {upper[i] * 1e3:.3f}] mm (tube limits "
                     f"± {margin_m * 1e3:g} mm)" if margin_m else
                     f"the tube limits [{lower[i] * 1e3:.3f}, {upper[i] * 1e3:.3f}] mm")
            raise ValueError(f"{name}: {tube_label(i)} = {arr[i] * 1e3:.3f} mm is outside {where}")
    return arr


def validate_lengths_batch(
    lengths: Any, geometry: ManipulatorGeometry, *, name: str = "lengths", check_limits: bool = False
) -> np.ndarray:
    """(N, tube_count) tube lengths [m] -> float64 array, or ValueError naming the row and tube."""
    try:
        arr = np.asarray(lengths, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not an array of numbers ({exc})") from None
    n = geometry.tube_count
    if arr.ndim != 2 or arr.shape[1] != n:
        raise ValueError(f"{name}: expected shape (N, {n}), got {arr.shape}")
    bad = ~np.isfinite(arr) | (arr <= 0.0)
    if check_limits:
        bad |= (arr < geometry.lower) | (arr > geometry.upper)
    if bad.any():
        row, col = np.argwhere(bad)[0]
        x = float(arr[row, col])
        if not math.isfinite(x):
            problem = "not finite"
        elif x <= 0.0:
            problem = "<= 0"
        else:
            problem = f"outside the tube limits [{geometry.lower[col]:.6g}, {geometry.upper[col]:.6g}] m"
        raise ValueError(f"{name}: row {row}, {tube_label(int(col))} = {x!r} m is {problem}")
    return arr
