"""The recipe benchmark's test set (benchmarks/recipes.py): Cycles-rendered
scenes that no training recipe resembles, made once per output folder from
assets the benchmark makes and owns there.

What differs from every training recipe (recipes/recipe_*.yaml):

* room textures: real images (two photographs and two measured terrain
  elevation maps that ship with matplotlib's sample data) where the training
  rooms and backgrounds are pvnet-data's procedural images;
* distractors: meshes made here with trimesh (a torus, a capsule, an annulus,
  a lumpy sphere, random convex hulls, a turned vase) where the training scenes
  drop boxes, cylinders, spheres and cones, and the composites none;
* lights: two or three spot lights, a dimmer and more coloured ceiling, less
  ambient light, where the training scenes have one spot;
* the renderer: Cycles for every test image, whatever the recipe was rendered with.

Three subsets, one seed of their own: ``clean`` (one instance, no
distractors), ``occluded`` (piles of 4 to 6 instances among 4 to 8 distractor
meshes dropped into a 0.5 m square, seen from low cameras; instances
annotated down to 30 % visible) and ``truncated``
(``pvnet-data truncate`` of the clean views: 40 to 60 % of each object inside
the image).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import yaml

__all__ = ["TEST_SEED", "SUBSETS", "held_out_distractors", "room_images", "test_spec", "make_test_sets",
           "subset_stats"]

TEST_SEED = 9001
SUBSETS = ("clean", "occluded", "truncated")
REPO = Path(__file__).resolve().parents[1]


def held_out_distractors(folder: Path, seed: int = TEST_SEED) -> list[Path]:
    """Distractor meshes no training recipe has, as coloured PLY files (metres) in ``folder``."""
    import trimesh

    rng = np.random.default_rng(seed)
    folder.mkdir(parents=True, exist_ok=True)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=0.04)
    lumpy = sphere.copy()
    lumpy.vertices *= (1 + 0.25 * np.sin(5 * lumpy.vertices[:, :1] / 0.04) * np.cos(3 * lumpy.vertices[:, 1:2] / 0.04))
    profile = np.array([[0.0, 0.0], [0.035, 0.0], [0.02, 0.04], [0.04, 0.09], [0.0, 0.09]])
    meshes = {
        "torus": trimesh.creation.torus(major_radius=0.045, minor_radius=0.015),
        "capsule": trimesh.creation.capsule(height=0.08, radius=0.02),
        "annulus": trimesh.creation.annulus(r_min=0.02, r_max=0.045, height=0.03),
        "lumpy": lumpy,
        "vase": trimesh.creation.revolve(profile),
    }
    for k in range(3):
        meshes[f"hull_{k}"] = trimesh.convex.convex_hull(rng.uniform(-0.05, 0.05, (24, 3)) * [1, 0.6, 0.4])
    paths = []
    for name, mesh in meshes.items():
        colour = np.append(rng.integers(30, 230, 3), 255).astype(np.uint8)
        mesh.visual = trimesh.visual.ColorVisuals(mesh, vertex_colors=np.tile(colour, (len(mesh.vertices), 1)))
        path = folder / f"{name}.ply"
        mesh.export(path)
        paths.append(path)
    return paths


def room_images(folder: Path) -> list[Path]:
    """Room textures of another kind than the training sets' procedural ones:
    the photographs and elevation maps of matplotlib's sample data, in ``folder``."""
    import matplotlib
    from matplotlib import cbook, colors, image

    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in ("grace_hopper.jpg", "Minduka_Present_Blue_Pack.png"):
        src = Path(cbook.get_sample_data(name, asfileobj=False))
        paths.append(Path(shutil.copy(src, folder / name)))
    light = colors.LightSource(azdeg=315, altdeg=45)
    for name, key, cmap in (("jacksboro_fault_dem.npz", "elevation", "gist_earth"),
                            ("topobathy.npz", "topo", "terrain")):
        with np.load(cbook.get_sample_data(name, asfileobj=False)) as z:
            elevation = np.asarray(z[key], np.float64)
        rgb = light.shade(elevation, cmap=matplotlib.colormaps[cmap], blend_mode="soft")
        path = folder / f"{Path(name).stem}.png"
        image.imsave(path, np.clip(rgb[..., :3], 0, 1))
        paths.append(path)
    return paths


def test_spec(subset: str, scale: dict, out: Path, assets: Path) -> dict:
    """The spec of the ``clean`` or ``occluded`` test scenes at ``scale``
    (:data:`benchmarks.recipes.SCALES`), rendered by Cycles into ``out``."""
    occluded = subset == "occluded"
    W, H = scale["size"]
    return {
        "schema": 1, "name": f"recipes_test_{subset}", "seed": TEST_SEED + (1 if occluded else 0),
        "objects": [{"id": 1, "name": "demo_duck", "mesh": str(REPO / "recipes/assets/demo_object.obj"),
                     "units": "m", "symmetric": False}],
        "keypoints": {"count": 8},
        "camera": {"width": W, "height": H, "K": scale["K"]},
        "backgrounds": {"dir": None},
        "renders": {"count": 0, "renderer": "cycles"},
        "scenes": {
            "count": scale["test_scenes"], "views": scale["test_views"],
            "instances": [4, 6] if occluded else [1, 1],
            "distractors": {"dir": str(assets / "distractors") if occluded else None, "units": "m",
                            "count": [4, 8] if occluded else [0, 0], "primitives": [0, 0]},
            "placement": "drop", "spawn_size_m": 0.5 if occluded else None,
            "room": {"size_m": 2.0, "height_m": 2.0, "texture_tile_m": 0.7, "textures_dir": str(assets / "rooms")},
            "lights": {"ceiling_intensity": [1.0, 2.5], "ceiling_color": [0.3, 1.0], "spots": [2, 3],
                       "spot_distance_m": [0.8, 1.6], "spot_elevation_deg": [15, 80], "spot_intensity": [1.0, 4.0],
                       "spot_cone_deg": 35, "ambient": [0.03, 0.12], "shadows": True},
            "cameras": {"distance_m": [0.4, 0.9], "elevation_deg": [5, 40] if occluded else [5, 89],
                        "inplane_deg": [-45, 45], "min_distance_m": 0.3},
            "materials": {"color_jitter": 0.15, "roughness": [0.2, 0.9], "metallic": [0.0, 0.3]},
            "min_visib_fract": 0.3,
        },
        "cycles": {"samples": scale["cycles_samples"], "device": scale.get("cycles_device", "CPU"), "seed": 5, "denoise": False, "max_bounces": 8},
        "output": {"dir": str(out), "shard_size": scale["test_views"], "image_format": "jpg"},
    }


def make_test_sets(out: Path, scale: dict, run_command) -> dict[str, Path]:
    """Make the assets, render the clean and occluded scenes by Cycles and
    truncate the clean ones; ``run_command(args)`` runs a ``pvnet-data``
    command. Returns subset -> its part folder."""
    assets = out / "assets"
    held_out_distractors(assets / "distractors")
    room_images(assets / "rooms")
    parts = {}
    for subset in ("clean", "occluded"):
        spec_file = out / f"{subset}.yaml"
        spec_file.write_text(yaml.safe_dump(test_spec(subset, scale, out / subset, assets), sort_keys=False))
        run_command(["render", str(spec_file), "--workers", str(scale["cycles_workers"]), "--quiet",
                     *scale["render_flags"]])
        parts[subset] = out / subset / "scenes"
    W, H = scale["size"]
    run_command(["truncate", str(parts["clean"]), "--out", str(out / "truncated"), "--visible", "0.4", "0.6",
                 "--size", f"{W}x{H}", "--seed", str(TEST_SEED), "--quiet", *scale["render_flags"]])
    parts["truncated"] = out / "truncated"
    return parts


def subset_stats(path: Path) -> dict:
    """Samples, annotated instances and the visible fractions of a test subset."""
    from pvnet_data import open_dataset

    ds = open_dataset(path)
    visib = np.asarray(ds.instance_table()["visib_fract"], np.float64)
    return {"path": str(path), "samples": len(ds), "instances": int(len(visib)),
            "visib_fract_min": float(visib.min()) if len(visib) else None,
            "visib_fract_median": float(np.median(visib)) if len(visib) else None}
