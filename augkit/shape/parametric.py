r"""A parametric car family: watertight metric car meshes from a few real-world proportions.

The issue's stand-in for the paper's 50 commercial CAD models. A car is a *loft*: a side
profile (top and bottom heights along the length) swept through cross-sections that narrow
towards the roof (tumblehome) and towards the bumpers (plan taper), with wheel arches cut out
of the lower outer body, closed at both ends; each of the four wheels is a separate closed
cylinder sitting in its arch. Every part is watertight and outward wound; the parts do not
overlap (so the union is the part-wise disjoint sum and ``mesh.volume`` is its volume).

Side profile, rear to front (heights above the ground)::

                 roof
          rear  ______   windscreen
        window /      \
     deck ____/        \____ cowl
     tail|                  \______ hood
         |                          | nose
          \__(  )__________(  )____/
              rear wheel  front wheel      --> +x (front)

Output frame: the canonical car frame of :mod:`augkit.shape.grid` — x forward, y down, z left,
origin at the bottom centre of the AABB (the wheels touch ``y = 0``), metres.

Parameter ranges per class live in ``assets_spec/parametric_cars.json`` (real car statistics,
cited there); :func:`sample_family` draws from them deterministically.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import trimesh
from scipy.interpolate import PchipInterpolator
from scipy.ndimage import gaussian_filter1d

from augkit.errors import ShapeSpaceError
from augkit.resources import assets_spec_dir
from augkit.shape.asset_record import CAR_CLASSES, AssetRecord

__all__ = ["CarParams", "generate_car", "load_family_spec", "sample_car_params", "sample_family", "SPEC_PATH"]

#: The family specification shipped with augkit.
SPEC_PATH = assets_spec_dir() / "parametric_cars.json"

#: Shortest roof a drawn car keeps, fraction of the length (see :func:`sample_car_params`).
MIN_ROOF_FRAC = 0.18

#: Ring vertices per side segment (bottom, ramp, outer floor, lower corner, side, greenhouse,
#: upper corner, top); the ring has ``2 * (1 + sum) - 2`` vertices.
_RING = dict(bottom=4, ramp=2, floor=3, corner=3, side=4, green=5, top_corner=3, top=5)


@dataclass(frozen=True)
class CarParams:
    """Shape parameters of one parametric car (metres, or fractions as named)."""

    length: float = 4.5
    """Bumper to bumper, metres."""
    width: float = 1.8
    """Body width without mirrors, metres."""
    height: float = 1.45
    """Ground to roof, metres."""
    wheelbase_frac: float = 0.6
    """Wheelbase as a fraction of the length."""
    front_overhang_share: float = 0.55
    """Share of the total overhang (length - wheelbase) in front of the front axle."""
    wheel_radius: float = 0.32
    """Tyre radius, metres."""
    tire_width: float = 0.2
    """Tyre width, metres."""
    ground_clearance: float = 0.22
    """Height of the body's lower edge (sills and underbody) between the axles, metres."""
    hood_frac: float = 0.25
    """Nose to windscreen base, fraction of the length."""
    windshield_frac: float = 0.15
    """Horizontal run of the windscreen, fraction of the length."""
    rear_window_frac: float = 0.12
    """Horizontal run of the rear window (or hatch glass), fraction of the length."""
    deck_frac: float = 0.17
    """Trunk deck (sedan) or tail (hatch) length, fraction of the length."""
    nose_height_frac: float = 0.43
    """Height of the front end's top, fraction of the height."""
    hood_front_height_frac: float = 0.56
    """Height of the hood's leading edge, fraction of the height."""
    cowl_height_frac: float = 0.66
    """Height of the windscreen base, fraction of the height."""
    belt_height_frac: float = 0.68
    """Beltline (window sill) height, fraction of the height."""
    deck_height_frac: float = 0.69
    """Trunk deck (or hatch lower edge) height, fraction of the height."""
    tail_height_frac: float = 0.5
    """Height of the rear end's top, fraction of the height."""
    tumblehome: float = 0.7
    """Roof width over body width (the local half-width of the station)."""
    plan_end_frac: float = 0.86
    """Width at the bumpers over the body width (plan-view rounding)."""
    plan_front_frac: float = 0.72
    """Width at the front bumper over the body width: the nose is rounder in plan than the tail
    (cubic taper over the front half, where ``plan_end_frac`` is a fifth-power one at the rear)."""
    door_width_frac: float = 0.95
    """Width of the body at the doors over its width at the wheel arches (the widest point)."""
    shoulder_frac: float = 0.93
    """Half-width at the beltline over the half-width at mid-height: the side curves in above
    half the height (a rounded shoulder)."""
    mirror_width: float = 0.11
    """How far each side mirror sticks out past the widest point of the body, metres (0: no
    mirrors). Not part of the KITTI box width (:attr:`width`)."""
    mirror_x_frac: float = 0.13
    """Mirror centre along x (ahead of the car's centre), fraction of the length."""
    hatch: bool = False
    """Hatchback (short tail behind a steep rear window) or sedan trunk; only changes the
    ranges drawn from, the geometry is set by ``deck_frac`` / ``deck_height_frac``."""

    @classmethod
    def from_mapping(cls, values: Mapping[str, Any], where: str = "<params>") -> "CarParams":
        """Build from a dict, rejecting unknown keys and listing the valid ones."""
        valid = {f.name for f in fields(cls)}
        unknown = sorted(set(values) - valid)
        if unknown:
            raise ShapeSpaceError(f"{where}: unknown car parameter(s) {unknown}; valid: {sorted(valid)}")
        return cls(**{k: (bool(v) if k == "hatch" else float(v)) for k, v in values.items()})


def _ring_half(
    hw, hw_top, y_bot, y_bot_out, z_in, y_belt, y_top, crown, rb=0.04, rt=0.06, shoulder=1.0, y_mid=None, ramp=0.03
):
    """(P, 2) (z, y_up) points of the right half of one cross-section, bottom centre to top centre."""
    n = _RING
    pts = [np.stack([np.linspace(0.0, z_in, n["bottom"] + 1), np.full(n["bottom"] + 1, y_bot)], 1)]
    t = np.linspace(0.0, 1.0, n["ramp"] + 1)[1:]
    s = t * t * (3 - 2 * t)  # smoothstep: the inner wall of the wheel arch
    pts.append(np.stack([z_in + ramp * t, y_bot + (y_bot_out - y_bot) * s], 1))
    pts.append(np.stack([np.linspace(z_in + ramp, hw - rb, n["floor"] + 1)[1:], np.full(n["floor"], y_bot_out)], 1))
    a = np.linspace(-np.pi / 2, 0.0, n["corner"] + 1)[1:]
    pts.append(np.stack([hw - rb + rb * np.cos(a), y_bot_out + rb + rb * np.sin(a)], 1))
    y = np.linspace(y_bot_out + rb, y_belt, n["side"] + 1)[1:]
    y0 = y_bot_out + rb if y_mid is None else max(min(y_mid, y_belt), y_bot_out + rb)
    hw_belt = hw * shoulder
    t = np.clip((y - y0) / max(y_belt - y0, 1e-6), 0.0, 1.0)
    pts.append(np.stack([hw - (hw - hw_belt) * t * t, y], 1))  # vertical, then curving in to the belt
    t = np.linspace(0.0, 1.0, n["green"] + 1)[1:]
    pts.append(np.stack([hw_belt + (hw_top - hw_belt) * t, y_belt + (y_top - rt - y_belt) * t], 1))
    a = np.linspace(0.0, np.pi / 2, n["top_corner"] + 1)[1:]
    pts.append(np.stack([hw_top - rt + rt * np.cos(a), y_top - rt + rt * np.sin(a) - crown], 1))
    z = np.linspace(hw_top - rt, 0.0, n["top"] + 1)[1:]
    pts.append(np.stack([z, y_top - crown * (z / hw_top) ** 2], 1))
    return np.concatenate(pts)


def _profiles(p: CarParams):
    """Top / bottom / belt heights (metres above ground) as callables of x, plus wheel layout."""
    L, H = p.length, p.height
    wb = p.wheelbase_frac * L
    overhang = L - wb
    x_fw = L / 2 - p.front_overhang_share * overhang
    x_rw = x_fw - wb
    roof_frac = 1.0 - p.hood_frac - p.windshield_frac - p.rear_window_frac - p.deck_frac
    if roof_frac < 0.15:
        raise ShapeSpaceError(f"car proportions leave a roof of {roof_frac:.3f} of the length (< 0.15): {p}")
    x_cowl = L / 2 - p.hood_frac * L
    x_roof_f = x_cowl - p.windshield_frac * L
    x_roof_r = x_roof_f - roof_frac * L
    x_deck_f = x_roof_r - p.rear_window_frac * L
    deck_h = p.deck_height_frac * H
    xs = [
        -L / 2,
        -L / 2 + 0.5 * p.deck_frac * L,
        x_deck_f,
        x_roof_r,
        0.5 * (x_roof_r + x_roof_f),
        x_roof_f,
        x_cowl,
        L / 2 - 0.06 * L,
        L / 2,
    ]
    ys = [
        p.tail_height_frac * H,
        deck_h - 0.01,
        deck_h,
        H - 0.015,
        H,
        H - 0.015,
        p.cowl_height_frac * H,
        p.hood_front_height_frac * H,
        p.nose_height_frac * H,
    ]
    # Piecewise linear (straight windscreen, roof, glass lines), corners rounded by a short
    # Gaussian (sigma 6 cm): PCHIP would flatten the glass into S-curves.
    fine = np.linspace(-L / 2, L / 2, int(np.ceil(L / 0.005)) + 1)
    prof = gaussian_filter1d(np.interp(fine, xs, ys), sigma=0.06 / (fine[1] - fine[0]), mode="nearest")

    def top(x):
        return np.interp(x, fine, prof)

    c = p.ground_clearance
    # Rear bumper's lower edge 12 cm above the sills, the front one level with them; the
    # underbody rises 3 cm at the axles (matched to the mean occupancy of real CAD cars).
    bottom = PchipInterpolator([-L / 2, x_rw, 0.5 * (x_rw + x_fw), x_fw, L / 2], [c + 0.12, c + 0.03, c, c + 0.03, c])
    return top, bottom, x_fw, x_rw


def generate_car(params: CarParams | Mapping[str, Any]) -> trimesh.Trimesh:
    """Build one parametric car mesh.

    Parameters
    ----------
    params : CarParams or mapping
        Shape parameters (see :class:`CarParams`); a mapping is validated by
        :meth:`CarParams.from_mapping`.

    Returns
    -------
    trimesh.Trimesh
        Body, four wheels and two side mirrors (7 disjoint watertight parts, 5 without mirrors,
        outward wound), in the canonical car frame (x forward, y down, z left, origin at the
        bottom centre of the AABB — the mirrors stick out symmetrically, so it is also the body
        box's); ``mesh.metadata["body_width"]`` is the width without mirrors (the KITTI box
        width, m); 11-12k triangles. Pure function: the same parameters give identical vertex bytes.

    Raises
    ------
    ShapeSpaceError
        Parameters that give no valid body (roof too short, arches above the beltline, ...).
    """
    p = params if isinstance(params, CarParams) else CarParams.from_mapping(params)
    L, W, H, R = p.length, p.width, p.height, p.wheel_radius
    if not (L > 0 and W > 0 and H > 0 and R > 0 and p.tire_width > 0):
        raise ShapeSpaceError(f"car dimensions must be positive, got {p}")
    top, bottom, x_fw, x_rw = _profiles(p)
    flare_sigma = R + 0.135

    def plan(x):
        xi = 2.0 * x / L
        end = 1.0 - (1.0 - p.plan_front_frac) * xi**3 if xi > 0 else 1.0 - (1.0 - p.plan_end_frac) * abs(xi) ** 5
        flare = max(np.exp(-0.5 * ((x - xw) / flare_sigma) ** 2) for xw in (x_rw, x_fw))
        return end * (p.door_width_frac + (1.0 - p.door_width_frac) * flare)

    plan_max = max(plan(x) for x in np.linspace(-L / 2, L / 2, 401))

    def half_width(x):
        """Body half-width at station x: plan taper at both ends, widest over the wheel arches; max W / 2."""
        return 0.5 * W * plan(x) / plan_max

    r_arch = R + 0.035
    inset = 0.015  # tyre outer face inside the body side
    rb, rt = 0.04, 0.05
    belt_h = p.belt_height_frac * H

    # Stations along x: uniform, plus dense ones over each arch and a pair at its edges so the
    # arch edge is a near-vertical wall.
    uniform = np.linspace(-L / 2, L / 2, 73)
    special = []
    for xw in (x_rw, x_fw):
        keep = np.abs(np.abs(uniform - xw)) > r_arch + 0.012
        uniform = uniform[keep]
        special.append(xw + np.linspace(-r_arch, r_arch, 21))
        special.append(xw + np.array([-r_arch - 0.003, r_arch + 0.003]))
    xs = np.unique(np.concatenate([uniform, *special]))

    rings = []
    for x in xs:
        hw = half_width(x)
        y_top = float(top(x))
        y_bot = float(bottom(x))
        y_belt = min(belt_h, y_top - rt - 0.015)
        green = np.clip((y_top - y_belt) / max(H - belt_h, 1e-3), 0.0, 1.0)
        hw_top = hw * (p.shoulder_frac + (p.tumblehome - p.shoulder_frac) * green)
        y_bot_out = y_bot
        for xw in (x_rw, x_fw):
            dx = x - xw
            if abs(dx) <= r_arch + 1e-9:
                arch = R + np.sqrt(max(r_arch**2 - dx**2, 0.0))
                limit = y_belt - rb - 0.015
                if limit < 2 * R + 0.01:
                    raise ShapeSpaceError(
                        f"wheel arch at x={x:.3f} m does not fit under the beltline ({y_belt:.3f} m) "
                        f"for wheel radius {R:.3f} m: {p}"
                    )
                y_bot_out = max(y_bot, min(arch, limit))
        z_in = hw - inset - p.tire_width - 0.036  # tyre inner face 6 mm past the arch ramp
        if y_belt - (y_bot_out + rb) < 0.02 or z_in <= 0.05 or hw_top - rt <= 0.05:
            raise ShapeSpaceError(f"degenerate cross-section at x={x:.3f} m: {p}")
        crown = 0.02 if green > 0.5 else 0.01
        half = _ring_half(hw, hw_top, y_bot, y_bot_out, z_in, y_belt, y_top, crown, rb, rt, p.shoulder_frac, 0.5 * H)
        ring = np.concatenate([half, half[-2:0:-1] * np.array([-1.0, 1.0])])  # mirror to z < 0
        rings.append(np.column_stack([np.full(len(ring), x), ring[:, 1], ring[:, 0]]))  # (x, y_up, z)
    rings = np.stack(rings)  # (S, M, 3)
    S, M, _ = rings.shape

    verts = rings.reshape(-1, 3)
    idx = np.arange(S * M).reshape(S, M)
    a, b = idx[:-1], np.roll(idx[:-1], -1, axis=1)
    c, d = np.roll(idx[1:], -1, axis=1), idx[1:]
    quads = np.stack([a, b, c, d], axis=-1).reshape(-1, 4)
    faces = [quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]
    # End caps: a fan to a centre vertex at each end.
    centres = np.stack([rings[0].mean(axis=0), rings[-1].mean(axis=0)])
    c0, c1 = S * M, S * M + 1
    ring0, ring1 = idx[0], idx[-1]
    faces.append(np.stack([np.full(M, c0), np.roll(ring0, -1), ring0], axis=1))
    faces.append(np.stack([np.full(M, c1), ring1, np.roll(ring1, -1)], axis=1))
    verts = np.concatenate([verts, centres])
    faces = np.concatenate(faces)
    # (x, y_up, z) -> canonical (x, y_down, z).
    verts = verts * np.array([1.0, -1.0, 1.0])
    body = trimesh.Trimesh(verts, faces, process=False)
    if body.volume < 0:
        body.faces = body.faces[:, ::-1]

    parts, mirrors = [body], []
    if p.mirror_width > 0:
        # A mirror housing (8 cm deep, 10 cm tall) on each side just above the beltline, 3 mm
        # clear of the body there so the parts stay disjoint (closed at any TSDF resolution).
        xm = p.mirror_x_frac * L
        hw_m = half_width(xm)
        z_in_m, z_out_m = p.shoulder_frac * hw_m + 0.003, 0.5 * W + p.mirror_width
        for side in (+1.0, -1.0):
            box = trimesh.creation.box(extents=[0.08, 0.10, z_out_m - z_in_m])
            box.apply_translation([xm, -(belt_h + 0.003 + 0.05), side * 0.5 * (z_in_m + z_out_m)])
            mirrors.append(box)
    parts += mirrors
    for xw in (x_rw, x_fw):
        hw = half_width(xw)
        zc = hw - inset - 0.5 * p.tire_width
        for side in (+1.0, -1.0):
            wheel = trimesh.creation.cylinder(radius=R, height=p.tire_width, sections=24)
            wheel.apply_translation([xw, -R, side * zc])
            parts.append(wheel)
    mesh = trimesh.util.concatenate(parts)
    lo, hi = mesh.bounds
    mesh.apply_translation([-0.5 * (lo[0] + hi[0]), -hi[1], -0.5 * (lo[2] + hi[2])])
    mesh.metadata["body_width"] = float(
        np.ptp(np.concatenate([q.vertices[:, 2] for q in parts if all(q is not m for m in mirrors)]))
    )
    return mesh


def load_family_spec(path: str | Path = SPEC_PATH) -> dict[str, dict[str, Any]]:
    """Read and validate ``assets_spec/parametric_cars.json``.

    Returns
    -------
    dict
        ``{car_class: {"hatch_probability": float, "ranges": {...}, "trunk": {...}, "hatch": {...}}}``
        with every range a ``(low, high)`` tuple of floats, ``low <= high``.

    Raises
    ------
    ShapeSpaceError
        Unknown classes or parameters (listing the valid ones), bad ranges, bad JSON.
    """
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ShapeSpaceError(f"{path}:{e.lineno}: invalid JSON: {e.msg}") from None
    if not isinstance(doc, dict) or "classes" not in doc:
        raise ShapeSpaceError(f"{path}: expected an object with 'classes'")
    unknown = sorted(set(doc) - {"_comment", "classes"})
    if unknown:
        raise ShapeSpaceError(f"{path}: unknown top-level key(s) {unknown}; valid: ['_comment', 'classes']")
    valid_params = {f.name for f in fields(CarParams)} - {"hatch"}
    out = {}
    for cls, block in doc["classes"].items():
        if cls not in CAR_CLASSES:
            raise ShapeSpaceError(f"{path}: unknown class {cls!r}; valid: {list(CAR_CLASSES)}")
        bad = sorted(set(block) - {"hatch_probability", "ranges", "trunk", "hatch"})
        if bad:
            raise ShapeSpaceError(
                f"{path}: class {cls}: unknown key(s) {bad}; valid: ['hatch', 'hatch_probability', 'ranges', 'trunk']"
            )
        parsed = {"hatch_probability": float(block.get("hatch_probability", 0.0))}
        for key in ("ranges", "trunk", "hatch"):
            rng_block = block.get(key, {})
            bad = sorted(set(rng_block) - valid_params)
            if bad:
                raise ShapeSpaceError(
                    f"{path}: class {cls}.{key}: unknown parameter(s) {bad}; valid: {sorted(valid_params)}"
                )
            parsed[key] = {}
            for name, r in rng_block.items():
                if not (
                    isinstance(r, list) and len(r) == 2 and all(isinstance(v, (int, float)) for v in r) and r[0] <= r[1]
                ):
                    raise ShapeSpaceError(
                        f"{path}: class {cls}.{key}.{name}: expected [low, high] with low <= high, got {r!r}"
                    )
                parsed[key][name] = (float(r[0]), float(r[1]))
        missing = sorted(valid_params - set(parsed["ranges"]))
        if missing:
            raise ShapeSpaceError(f"{path}: class {cls}.ranges: missing parameter(s) {missing}")
        out[cls] = parsed
    return out


def sample_car_params(spec_class: Mapping[str, Any], rng: np.random.Generator) -> CarParams:
    """Draw one :class:`CarParams` from a class block of :func:`load_family_spec`.

    Every parameter is uniform in its range; when hood, windscreen, rear window and deck leave
    less than :data:`MIN_ROOF_FRAC` of the length for the roof, the four are scaled down
    together until they leave exactly that.
    """
    hatch = bool(rng.random() < spec_class["hatch_probability"])
    ranges = dict(spec_class["ranges"])
    ranges.update(spec_class["hatch" if hatch else "trunk"])
    values = {name: float(rng.uniform(*ranges[name])) for name in sorted(ranges)}
    parts = ("hood_frac", "windshield_frac", "rear_window_frac", "deck_frac")
    total = sum(values[k] for k in parts)
    if total > 1.0 - MIN_ROOF_FRAC:  # keep a roof: scale the four side-profile parts down together
        for k in parts:
            values[k] *= (1.0 - MIN_ROOF_FRAC) / total
    return CarParams(hatch=hatch, **values)


def sample_family(
    n_per_class: int = 13, seed: int = 0, spec_path: str | Path = SPEC_PATH
) -> list[tuple[AssetRecord, trimesh.Trimesh]]:
    """Draw ``n_per_class`` cars of every class (4 classes: 13 per class gives 52 assets).

    Car ``i`` of class ``c`` uses ``np.random.default_rng([seed, c_index, i])``, so it does not
    depend on ``n_per_class`` and the same seed gives identical vertex bytes.

    Returns
    -------
    list of (AssetRecord, trimesh.Trimesh)
        In class order :data:`augkit.shape.asset_record.CAR_CLASSES`, then by index. Meshes are in
        the canonical car frame; ``record.dims_lhw`` is their AABB extent ``(l, h, w)``;
        ``record.path`` is ``parametric:<class>/<i>?seed=<seed>`` (see
        :func:`augkit.shape.assets.load_asset`).
    """
    if n_per_class < 1:
        raise ValueError(f"n_per_class must be >= 1, got {n_per_class}")
    spec = load_family_spec(spec_path)
    out = []
    for ci, cls in enumerate(CAR_CLASSES):
        for i in range(n_per_class):
            rec, mesh = parametric_asset(cls, i, seed, spec=spec, ci=ci)
            out.append((rec, mesh))
    return out


def parametric_asset(car_class: str, index: int, seed: int = 0, *, spec=None, ci: int | None = None):
    """One member of the family: ``(AssetRecord, mesh)`` for class ``car_class``, number ``index``."""
    if car_class not in CAR_CLASSES:
        raise ShapeSpaceError(f"unknown car class {car_class!r}; valid: {list(CAR_CLASSES)}")
    spec = load_family_spec() if spec is None else spec
    ci = CAR_CLASSES.index(car_class) if ci is None else ci
    rng = np.random.default_rng([seed, ci, index])
    params = sample_car_params(spec[car_class], rng)
    mesh = generate_car(params)
    ext = mesh.extents
    w_body = float(mesh.metadata["body_width"])
    rec = AssetRecord(
        name=f"parametric_{car_class}_{index:02d}",
        source="augkit parametric family (assets_spec/parametric_cars.json)",
        licence="MIT (generated by augkit)",
        car_class=car_class,
        dims_lhw=(round(float(ext[0]), 4), round(float(ext[1]), 4), round(w_body, 4)),
        width_mirrors=round(float(ext[2]), 4),
        path=f"parametric:{car_class}/{index}?seed={seed}",
        notes=("hatchback" if params.hatch else "sedan/trunk")
        + f"; wheelbase {params.wheelbase_frac * params.length:.2f} m",
    )
    return rec, mesh
