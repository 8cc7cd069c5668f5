"""The tuning / held-out split of simulated scenes (issue 20, docs/held-out.md).

A ``SceneSpec`` names one scene: plant preset, seed, background, depth-noise profile and preset
overrides. ``scenes("tuning")`` are the scenes any parameter may be tuned on; ``scenes(
"held_out")`` the scenes figures are reported on (other seeds, other backgrounds, a noise profile
no tuning scene uses, stem variants); ``scenes("paper")`` the four paper presets as every figure
before issue 20 was measured. No (plant, seed, background, noise) is in two splits.

``sequence(spec)`` renders the spec's climb; ``gt_points(spec)`` its labelled ground truth,
background surfaces within the D405's range included.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator, Sequence

import numpy as np

from .camera import D405SensorConfig, D405Camera
from .depth_model import NOISE_PROFILES, noise_profile
from .errors import SimError
from .meshing import sample_triangles
from .plant import LABEL_OTHER, Plant
from .plants import make_plant
from .robot import RobotState
from .scene import Scene, background, make_scene, near_parts, room_parts
from .sequence import SimFrame, TurningClimb, climb_sequence

CROPS: tuple[str, ...] = ("tomato", "pepper", "cucumber")
PAPER: tuple[str, ...] = ("dracaena", "olea", "monstera", "ficus")
SPLITS: tuple[str, ...] = ("tuning", "held_out", "paper")


@dataclass(frozen=True)
class SceneSpec:
    """One simulated scene; ``make_plant``/``make_scene``/``camera`` build its parts."""

    name: str  # unique, readable, e.g. "tomato-s101-curtain_striped-d405_harsh"
    plant: str  # preset name (sim.plants.PRESETS)
    seed: int  # plant, lighting and noise seed
    background: str  # key of sim.scene.BACKGROUNDS
    noise: str  # key of sim.depth_model.NOISE_PROFILES
    split: str  # "tuning", "held_out" or "paper" ("custom": a one-off, e.g. from `sim export`)
    overrides: tuple = field(default=())  # (key, value) pairs passed to the preset

    def make_plant(self) -> Plant:
        return make_plant(self.plant, self.seed, **dict(self.overrides))

    def make_scene(self, plant: Plant | None = None) -> Scene:
        """The ray-casting scene; crops get seeded lighting (strength, colour, direction)."""
        p = plant if plant is not None else self.make_plant()
        return make_scene(p, background(self.background), self.seed, vary_lighting=self.plant in CROPS)

    def camera(self, width: int = 424, height: int = 240) -> D405Camera:
        """A D405 with this spec's noise profile, seeded by the spec."""
        return D405Camera(width, height, noise=True, seed=self.seed,
                          config=D405SensorConfig(depth=noise_profile(self.noise)))


def _spec(plant: str, seed: int, bg: str, noise: str, split: str, overrides: tuple = ()) -> SceneSpec:
    name = f"{plant}-s{seed}-{bg}-{noise}" + "".join(f"-{k}={v}" for k, v in overrides)
    return SceneSpec(name, plant, seed, bg, noise, split, tuple(overrides))


def _tuning() -> list[SceneSpec]:
    out = []
    for crop in CROPS:
        for seed in range(5):
            for bg in ("lab", "wall40"):
                out.append(_spec(crop, seed, bg, "d405", "tuning"))
        # the artifact kinds of the held-out sensor, at other values (d405_rough)
        for seed, bg in ((5, "wall40"), (6, "none")):
            out.append(_spec(crop, seed, bg, "d405_rough", "tuning"))
    # the kinds of variant the held-out part has, at other values and seeds
    out += [_spec("tomato", 7, "lab", "d405", "tuning", (("stem_diameter_mm", 6.5),)),
            _spec("pepper", 7, "wall40", "d405", "tuning", (("stem_colour", 0.75),)),
            _spec("cucumber", 7, "wall40", "d405", "tuning", (("support", "post"),))]
    # a wall the camera sees inside its range (looking up the stem it sees wall40 at 0.5 m+)
    for crop in CROPS:
        out += [_spec(crop, 8, "wall30", "d405", "tuning"), _spec(crop, 9, "wall30", "d405", "tuning"),
                _spec(crop, 10, "wall30", "d405_rough", "tuning")]
    return out


# Held-out: seeds 100+, the backgrounds no tuning scene has, the d405_harsh profile, variants.
_HELD_OUT = (
    ("tomato", 100, "curtain_striped", ()),
    ("tomato", 101, "wall25", ()),
    ("tomato", 102, "curtain_striped", (("stem_diameter_mm", 15.0),)),
    ("pepper", 100, "wall25", ()),
    ("pepper", 101, "curtain_striped", ()),
    ("pepper", 102, "wall25", (("stem_colour", "brown"),)),
    ("cucumber", 100, "curtain_striped", (("support", "post"),)),
    ("cucumber", 101, "wall25", ()),
    ("cucumber", 102, "curtain_striped", (("stem_diameter_mm", 5.0),)),
)


def scenes(split: str, crops: Sequence[str] | None = None) -> list[SceneSpec]:
    """The scenes of ``split`` ("tuning", "held_out" or "paper"), optionally only of ``crops``
    (plant names: crops for tuning/held_out, paper presets for "paper")."""
    if split not in SPLITS:
        raise SimError(f"unknown split {split!r}; known: {', '.join(SPLITS)}")
    if split == "paper":
        out = [_spec(p, 0, "lab", "d405", "paper") for p in PAPER]
        known = PAPER
    elif split == "tuning":
        out, known = _tuning(), CROPS
    else:
        out = [_spec(c, s, bg, "d405_harsh", "held_out", ov) for c, s, bg, ov in _HELD_OUT]
        known = CROPS
    if crops is not None:
        bad = [c for c in crops if c not in known]
        if bad:
            raise SimError(f"no {', '.join(map(repr, bad))} in split {split!r}; its plants: {', '.join(known)}")
        out = [s for s in out if s.plant in crops]
    return out


def find(name: str) -> SceneSpec:
    """The spec of that name in any split (one ``SimError`` naming a few known ones otherwise)."""
    for split in SPLITS:
        for s in scenes(split):
            if s.name == name:
                return s
    raise SimError(f"unknown scene {name!r}; e.g. {', '.join(s.name for s in scenes('held_out')[:3])}")


def start_s(spec: SceneSpec) -> float:
    """Where the climb starts on the main stem: 4-16 cm up, seeded, so the views differ."""
    return 0.04 + 0.12 * float(np.random.default_rng(spec.seed + 313).random())


def sequence(spec: SceneSpec, n_frames: int = 120, width: int = 424, height: int = 240,
             plant: Plant | None = None) -> Iterator[SimFrame]:
    """The robot climbing the spec's main stem at 30 fps, turning round it by +-0.9 rad every 4 s
    (about the side away from the support), rendered with the spec's background and noise.
    Paper scenes are the plain ``climb_sequence`` every figure before issue 20 used, frame for
    frame."""
    p = plant if plant is not None else spec.make_plant()
    if spec.split == "paper":
        return climb_sequence(p, n_frames, width, height, spec.seed)
    scene = spec.make_scene(p)
    ctl = TurningClimb(setpoint_m=float(p.meta.get("d_tof_m", 0.020)))
    return climb_sequence(p, n_frames, width, height, spec.seed, noise_profile=spec.noise, scene=scene,
                          start=RobotState(0, start_s(spec), 0.0, None), controller=ctl)


def _skeleton_points(plant: Plant, step: float = 0.01) -> np.ndarray:
    pts = []
    for seg in plant.skeleton.segments:
        s = np.arange(0.0, seg.length + step, step)
        pts.append(np.stack([np.interp(s, seg.s, seg.points[:, k]) for k in range(3)], 1))
    return np.concatenate(pts)


def _split_long(tri: np.ndarray, h: float) -> np.ndarray:
    """Bisect triangles (T,3,3) across their longest edge until no edge is longer than ``h``."""
    for _ in range(40):
        e = np.stack([np.linalg.norm(tri[:, (k + 1) % 3] - tri[:, k], axis=1) for k in range(3)], 1)
        k = np.argmax(e, axis=1)
        long = e[np.arange(len(tri)), k] > h
        if not long.any():
            return tri
        t, kk = tri[long], k[long]
        i = np.arange(len(t))
        a, b, c = t[i, kk], t[i, (kk + 1) % 3], t[i, (kk + 2) % 3]
        m = 0.5 * (a + b)
        tri = np.concatenate([tri[~long], np.stack([a, m, c], 1), np.stack([m, b, c], 1)])
    return tri


def gt_points(spec: SceneSpec, n: int = 200000, plant: Plant | None = None,
              seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Area-uniform labelled surface samples (points (N,3), labels uint8 1 stem/2 leaf/3 other).

    ``n`` samples of the plant (its pot and support included, as ``export_ground_truth``), and
    the background surfaces the D405 can measure, at the same density (so a voxel on a wall is
    judged like one on a leaf): those within its range (0.5 m, plus the camera's 5 cm offset
    from the stem) of some point of the plant's stems. N = n plus the background samples."""
    from scipy.spatial import cKDTree

    p = plant if plant is not None else spec.make_plant()
    pts, lab = p.sample_surface(n, seed=seed)
    bg = background(spec.background)
    parts = room_parts(p, bg) + near_parts(p, bg)
    if not parts:
        return pts, lab
    reach = NOISE_PROFILES[spec.noise].max_range_m + 0.05
    tree = cKDTree(_skeleton_points(p))
    h = 0.05
    tri = _split_long(np.concatenate([q.vertices[q.triangles] for q in parts]), h)
    z0 = min(float(seg.points[:, 2].min()) for seg in p.skeleton.segments)
    near = tree.query(tri.mean(axis=1), distance_upper_bound=reach + h)[0] <= reach + h
    tri = tri[near & (tri[:, :, 2].max(axis=1) >= z0)]
    if not len(tri):
        return pts, lab
    density = n / sum(q.area() for q in p.parts)
    rng = np.random.default_rng(seed + 1)
    area = float(0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).sum())
    cand = sample_triangles(tri, int(round(area * density)), rng)[0]
    bg_pts = cand[(tree.query(cand, distance_upper_bound=reach)[0] <= reach) & (cand[:, 2] >= z0)]
    return (np.concatenate([pts, bg_pts]),
            np.concatenate([lab, np.full(len(bg_pts), LABEL_OTHER, np.uint8)]))
