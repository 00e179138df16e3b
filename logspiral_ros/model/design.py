"""Gripper design: the parameters in ``config/gripper.yaml`` and everything derived from them.

Geometry convention (see README, "The gripper model"):
- joint i (1-based) sits on the body's central axis at the proximal face of segment i;
  joint 1 is the base frame origin. Uncurled, the chain points along +x and curls
  towards +y (positive joint angles, about +z).
- The uncurled body is an exact cone with the log spiral's taper angle, so segment i has
  proximal width w_i = w_1 * s**(i-1), distal width s*w_i and length
  l_i = w_i * (1 - s) / (2 tan(phi/2)).
- The curl-side half of every face is tilted by dtheta/2, so neighbours touch there at
  q = +dtheta (the spiral); the back half is tilted by back_gap/2, so they touch at
  q = -back_gap. These two contacts are the joint limits.
"""
from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import yaml

PACKAGE_ROOT = Path(__file__).resolve().parents[2]


class DesignError(ValueError):
    """An invalid design parameter; the message names the field and the allowed range."""


@dataclasses.dataclass(frozen=True)
class DesignParams:
    """Raw design parameters, SI units (angles in rad). Values come from ``config/gripper.yaml``."""

    n_segments: int
    scale: float
    dtheta: float
    back_gap: float
    base_width: float
    half_depth: float
    draft: float
    middle_layer_ratio: float
    hinge_length_ratio: float
    cable_offset_ratio: float
    cable_half_gap_ratio: float
    density: float
    youngs_modulus: float
    damping_ratio: float
    gravity: float
    pulley_radius: float
    joint_velocity_limit: float
    cable_stiffness: float
    cable_friction: float        # capstan coefficient of the cable in its routing holes

    def __post_init__(self) -> None:
        _validate(self)

    def replace(self, **changes: float) -> 'DesignParams':
        return dataclasses.replace(self, **changes)


# YAML key -> (field, factor to SI). Degrees only at this edge.
_YAML_FIELDS = {
    'n_segments': ('n_segments', None),
    'scale': ('scale', 1.0),
    'dtheta_deg': ('dtheta', math.pi / 180.0),
    'back_gap_deg': ('back_gap', math.pi / 180.0),
    'base_width_m': ('base_width', 1.0),
    'half_depth_m': ('half_depth', 1.0),
    'draft_deg': ('draft', math.pi / 180.0),
    'middle_layer_ratio': ('middle_layer_ratio', 1.0),
    'hinge_length_ratio': ('hinge_length_ratio', 1.0),
    'cable_offset_ratio': ('cable_offset_ratio', 1.0),
    'cable_half_gap_ratio': ('cable_half_gap_ratio', 1.0),
    'density_kg_m3': ('density', 1.0),
    'youngs_modulus_pa': ('youngs_modulus', 1.0),
    'damping_ratio': ('damping_ratio', 1.0),
    'gravity_m_s2': ('gravity', 1.0),
    'pulley_radius_m': ('pulley_radius', 1.0),
    'joint_velocity_limit_rad_s': ('joint_velocity_limit', 1.0),
    'cable_stiffness_n_per_m': ('cable_stiffness', 1.0),
    'cable_friction_coefficient': ('cable_friction', 1.0),
}

# field -> (low, high, low_open, high_open), checked in SI
_RANGES = {
    'scale': (0.0, 1.0, True, True),
    'dtheta': (0.0, math.pi / 2, True, True),
    'back_gap': (0.0, math.pi / 2, False, True),
    'base_width': (0.0, 1.0, True, False),
    'half_depth': (0.0, 1.0, True, False),
    'draft': (0.0, math.radians(45.0), False, True),
    'middle_layer_ratio': (0.0, 0.5, True, True),
    'hinge_length_ratio': (0.0, 1.0, True, False),
    'cable_offset_ratio': (0.0, 0.5, True, True),
    'cable_half_gap_ratio': (0.0, 0.5, True, True),
    'density': (0.0, 1e5, True, False),
    'youngs_modulus': (0.0, 1e12, True, False),
    'damping_ratio': (0.0, 10.0, False, False),
    'gravity': (0.0, 100.0, False, False),
    'pulley_radius': (0.0, 1.0, True, False),
    'joint_velocity_limit': (0.0, 1e3, True, False),
    'cable_stiffness': (0.0, 1e9, True, False),
    'cable_friction': (0.0, 2.0, False, False),
}


def _range_text(low: float, high: float, low_open: bool, high_open: bool) -> str:
    return f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"


SEGMENTS = (2, 200)   # n_segments, inclusive


def yaml_range(key: str) -> str:
    """The range a ``gripper:`` key allows, in the file's units, as _validate checks it."""
    field, factor = _YAML_FIELDS[key]
    if field not in _RANGES:
        return f'in [{SEGMENTS[0]}, {SEGMENTS[1]}]'
    low, high, low_open, high_open = _RANGES[field]
    return 'in ' + _range_text(round(low / factor, 9), round(high / factor, 9), low_open,
                               high_open)


def _in_range(field: str, value: object) -> bool:
    if field not in _RANGES:
        return not isinstance(value, bool) and isinstance(value, (int, np.integer)) \
            and SEGMENTS[0] <= value <= SEGMENTS[1]
    low, high, low_open, high_open = _RANGES[field]
    return isinstance(value, (int, float)) and not isinstance(value, bool) \
        and math.isfinite(value) \
        and (value > low if low_open else value >= low) \
        and (value < high if high_open else value <= high)


def check_yaml_value(key: str, value: object) -> None:
    """DesignError if one ``gripper:`` value is outside its own range (in the file's
    units); what depends on several values is checked with the whole design."""
    field, factor = _YAML_FIELDS[key]
    si = value * factor if factor is not None and isinstance(value, (int, float)) else value
    if not _in_range(field, si):
        raise DesignError(f'gripper.{key}: must be {yaml_range(key)}, got {value!r}')


def _validate(p: DesignParams) -> None:
    if not _in_range('n_segments', p.n_segments):
        raise DesignError(f'n_segments: must be an integer in [{SEGMENTS[0]}, {SEGMENTS[1]}], '
                          f'got {p.n_segments!r}')
    for name, (low, high, low_open, high_open) in _RANGES.items():
        value = getattr(p, name)
        if not _in_range(name, value):
            raise DesignError(
                f'{name}: must be a finite number in {_range_text(low, high, low_open, high_open)}'
                f' (SI units), got {value!r}')
    if p.cable_half_gap_ratio <= p.cable_offset_ratio * math.tan(p.dtheta / 2):
        raise DesignError(
            'cable_half_gap_ratio: the cable holes must lie in the segments, outside the '
            f'gap: need > cable_offset_ratio*tan(dtheta/2) = '
            f'{p.cable_offset_ratio * math.tan(p.dtheta / 2):.4f}, got {p.cable_half_gap_ratio}')


def default_params_path() -> Path:
    """``config/gripper.yaml`` from the source tree, else from the ament share directory."""
    source = PACKAGE_ROOT / 'config' / 'gripper.yaml'
    if source.exists():
        return source
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory('logspiral_ros')) / 'config' / 'gripper.yaml'


def params_from_dict(values: dict) -> DesignParams:
    """Design parameters from the ``gripper:`` mapping of a parameter file (YAML units)."""
    unknown = sorted(set(values) - set(_YAML_FIELDS))
    if unknown:
        raise DesignError(f'gripper.{unknown[0]}: unknown design parameter; allowed: '
                          + ', '.join(sorted(_YAML_FIELDS)))
    missing = sorted(set(_YAML_FIELDS) - set(values))
    if missing:
        raise DesignError(f'gripper.{missing[0]}: missing design parameter')
    kwargs = {}
    for key, value in values.items():
        field, factor = _YAML_FIELDS[key]
        if factor is not None:
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise DesignError(f'gripper.{key}: must be a number, got {value!r}')
            value = float(value) * factor
        kwargs[field] = value
    try:
        return DesignParams(**kwargs)
    except DesignError as err:
        key = next(k for k, (f, _) in _YAML_FIELDS.items() if str(err).startswith(f + ':'))
        raise DesignError(f'gripper.{key} ({err})') from None


def load_params(path: str | Path | None = None) -> DesignParams:
    """Read the ``gripper`` parameters of the first node section in a ROS parameter file."""
    return params_from_dict(load_values(path))


def load_values(path: str | Path | None = None) -> dict:
    """The ``gripper:`` mapping of the first node section of a ROS parameter file, as
    written (YAML units; default config/gripper.yaml). Not yet validated."""
    path = Path(path) if path is not None else default_params_path()
    try:
        document = yaml.safe_load(path.read_text())
    except OSError as err:
        raise DesignError(f'params file {path}: cannot read ({err.strerror})') from None
    except yaml.YAMLError as err:   # its text spans lines: the place and the problem only
        mark = getattr(err, 'problem_mark', None)
        at = f' at line {mark.line + 1}, column {mark.column + 1}' if mark else ''
        problem = getattr(err, 'problem', None) or 'parse error'
        raise DesignError(f'params file {path}: not valid YAML{at} ({problem})') from None
    if document is not None and not isinstance(document, dict):
        raise DesignError(f'params file {path}: must be a mapping of node sections '
                          f'(<node>: ros__parameters: ...), got {_kind(document)}')
    for name, section in (document or {}).items():
        if not isinstance(section, dict):
            raise DesignError(f'params file {path}: section {name!r} must be a mapping '
                              f'with ros__parameters, got {_kind(section)}')
        params = section.get('ros__parameters')
        if not isinstance(params, dict):
            raise DesignError(f'params file {path}: {name}.ros__parameters must be a '
                              f'mapping, got {_kind(params)}')
        values = params.get('gripper')
        if values is not None and not isinstance(values, dict):
            raise DesignError(f'params file {path}: {name}.ros__parameters.gripper must be '
                              f'a mapping, got {_kind(values)}')
        if values is not None:
            return values
    raise DesignError(f'params file {path}: no <node>: ros__parameters: gripper: section')


def _kind(value: object) -> str:
    return {list: 'a list', str: 'a string', type(None): 'nothing'}.get(
        type(value), type(value).__name__)


def params_to_yaml_dict(p: DesignParams) -> dict:
    out = {}
    for key, (field, factor) in _YAML_FIELDS.items():
        value = getattr(p, field)
        out[key] = value if factor is None else value / factor
    return out


def taper_angle(b: float) -> float:
    """Full taper angle of the uncurled cone of a log spiral with growth rate b (rad)."""
    e = math.exp(2 * math.pi * b)
    return 2 * math.atan(b * (e - 1) / (math.sqrt(b * b + 1) * (e + 1)))


def b_for_taper(phi: float) -> float:
    """Inverse of :func:`taper_angle` (monotonic in b), by bisection."""
    low, high = 1e-9, 10.0
    for _ in range(200):
        mid = 0.5 * (low + high)
        low, high = (mid, high) if taper_angle(mid) < phi else (low, mid)
    return 0.5 * (low + high)


def with_taper(p: DesignParams, phi: float) -> DesignParams:
    """The design with taper angle phi: dtheta, base width and depth are held fixed and
    the scale follows from b = -ln(scale)/dtheta (so every segment is re-derived)."""
    return p.replace(scale=math.exp(-b_for_taper(phi) * p.dtheta))


@dataclasses.dataclass(frozen=True)
class Design:
    """Derived quantities, arrays indexed by segment/joint 0..N-1 (base first)."""

    params: DesignParams
    b: float                  # spiral growth rate, rho = a exp(b theta)
    a: float                  # inner spiral coefficient (spiral through the body's inner edge)
    a_central: float          # central spiral coefficient a1
    taper: float              # full taper angle phi (rad)
    length: np.ndarray        # l_i, joint i to joint i+1 (m)
    width: np.ndarray         # proximal face width delta_i (m)
    sigma: np.ndarray         # middle-layer thickness (m)
    depth: np.ndarray         # extrusion depth (m)
    lower: np.ndarray         # joint lower limit (rad)
    upper: np.ndarray         # joint upper limit (rad)
    stiffness: np.ndarray     # k_i = E I / l_hinge (N*m/rad)
    cable_offset: np.ndarray  # d_i, lateral cable hole offset (m): moment arm at q = 0
    cable_half_gap: np.ndarray  # a_i, axial hole distance from the joint (m)
    mass: np.ndarray          # kg
    com: np.ndarray           # (N, 3) in the segment frame (m)
    inertia: np.ndarray       # (N, 3, 3) about the COM, segment frame axes (kg m^2)

    @property
    def n(self) -> int:
        return self.params.n_segments

    @property
    def total_length(self) -> float:
        return float(self.length.sum())

    @property
    def total_mass(self) -> float:
        return float(self.mass.sum())

    def joint_names(self) -> list[str]:
        return [f'joint_{i + 1}' for i in range(self.n)]

    def segment_names(self) -> list[str]:
        return [f'segment_{i + 1}' for i in range(self.n)]


def derive(p: DesignParams) -> Design:
    """All derived geometry, mass properties, limits and stiffness of a design."""
    from logspiral_ros.model.segment import mass_properties

    n = p.n_segments
    b = -math.log(p.scale) / p.dtheta
    phi = taper_angle(b)
    sizes = p.scale ** np.arange(n)
    width = p.base_width * sizes
    length = width * (1 - p.scale) / (2 * math.tan(phi / 2))
    depth = 2 * p.half_depth * sizes
    sigma = p.middle_layer_ratio * width
    hinge = p.hinge_length_ratio * width
    stiffness = p.youngs_modulus * (depth * sigma ** 3 / 12.0) / hinge
    e = math.exp(2 * math.pi * b)
    # The base face (width w_1) spans one turn of the band: w_1 = a e^{b theta_1}(e^{2 pi b}-1);
    # theta_1 = 0 is chosen at the base face, fixing a.
    a = p.base_width / (e - 1)
    props = [mass_properties(p, i, float(width[i]), float(length[i]), float(depth[i]))
             for i in range(n)]
    return Design(
        params=p, b=b, a=a, a_central=0.5 * a * (e + 1), taper=phi,
        length=length, width=width, sigma=sigma, depth=depth,
        lower=np.full(n, 0.0 - p.back_gap), upper=np.full(n, p.dtheta),
        stiffness=stiffness,
        cable_offset=p.cable_offset_ratio * width,
        cable_half_gap=p.cable_half_gap_ratio * width,
        mass=np.array([m for m, _, _ in props]),
        com=np.array([c for _, c, _ in props]),
        inertia=np.array([inertia for _, _, inertia in props]),
    )


def load_design(path: str | Path | None = None) -> Design:
    return derive(load_params(path))
