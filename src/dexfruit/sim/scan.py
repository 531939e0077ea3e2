"""Turntable scans of a simulated fruit, with ground truth from its damage state.

The paper films each fruit suspended on fishing line while a webcam circles it
(Section IV-B). Here the fruit instance of the pick-and-place world (fresh, or after
damaging grasps) hangs in front of a plain backdrop under fixed lights, and a camera
circles it once on a gently rising and falling path so top and bottom are seen.
Outputs, in the layout nerfstudio users know:

    DIR/video.mp4            the "webcam video"
    DIR/images/frame_*.png   the frames
    DIR/transforms.json      intrinsics + camera-to-world (OpenGL axes) per frame
    DIR/masks/fruit_*.png    ground-truth fruit mask per frame (255 = fruit)
    DIR/masks/bruise_*.png   ground-truth bruise mask per frame (255 = bruised surface)
    DIR/ground_truth.json    true bruised surface %, fruit record, per-frame mask paths

The ground truth comes from the simulator's per-patch damage, projected through the
rendered depth, independently of any reconstruction method.
"""

from __future__ import annotations

import json
import os
import shutil
from dataclasses import asdict, replace
from pathlib import Path

import mujoco
import numpy as np
from PIL import Image
from scipy.spatial import cKDTree
from tqdm import tqdm

from dexfruit.rotations import matrix_to_rot6d
from dexfruit.sim.catalogue import load_catalogue
from dexfruit.sim.config import ScanConfig
from dexfruit.sim.damage import BRUISED_AT, DamageState
from dexfruit.sim.env import PickPlaceEnv
from dexfruit.sim.fruit_geometry import paint_damage
from dexfruit.sim.scene import add_fruit_assets
from dexfruit.sim.world import TOP_DOWN, FruitWorld
from dexfruit.tactile import TAU
from dexfruit.video import write_video

DAMAGING_SERVO_N_PER_MM = 8.0
"""Jaw servo stiffness of the rigid gripper that damages scanned fruit: 6 mm past contact is
then ~3 N per finger on a strawberry."""


def damaging_grasps(env: PickPlaceEnv, n: int, extra_mm: float = 6.0) -> None:
    """Squeeze the env's current fruit `n` times, `extra_mm` per finger past contact.

    The over-squeeze a careless rigid gripper gives (`scan_fruit` scans with a stiff jaw
    servo, `DAMAGING_SERVO_N_PER_MM`); each grasp finds a new random yaw.
    """
    rot = matrix_to_rot6d(TOP_DOWN)
    opening = env.world.catalogue.gripper.max_opening
    for _ in range(n):
        obs, info = env.reset(options={"same_fruit": True})
        grasp = info["grasp_point"]
        for target in (grasp + [0, 0, 0.05], grasp):
            for _ in range(10):
                obs, *_, info = env.step(np.r_[target, rot, 0.0])
        closure = 0.25
        while min(info["tactile_energy"]) < TAU and closure < 1.0:
            closure += 0.01
            obs, *_, info = env.step(np.r_[grasp, rot, closure])
        width = (1.0 - obs["pose"][9]) * opening
        squeeze = 1.0 - (width - 2e-3 * extra_mm) / opening
        for _ in range(15):
            env.step(np.r_[grasp, rot, squeeze])
        for _ in range(5):
            env.step(np.r_[grasp + [0, 0, 0.05], rot, 0.0])


def _scan_model(world: FruitWorld, config: ScanConfig) -> mujoco.MjModel:
    mj = mujoco.MjSpec()
    mj.visual.headlight.ambient = [0.35, 0.35, 0.35]
    mj.visual.headlight.diffuse = [0.0, 0.0, 0.0]  # the headlight moves with the camera
    mj.visual.headlight.specular = [0.0, 0.0, 0.0]
    mj.visual.global_.fovy = config.fovy_deg
    mj.visual.global_.offwidth = max(640, config.image_size)
    mj.visual.global_.offheight = max(480, config.image_size)
    mj.visual.quality.shadowsize = 0
    rgb = list(config.backdrop_rgb)
    mj.add_texture(
        name="backdrop",
        type=mujoco.mjtTexture.mjTEXTURE_SKYBOX,
        builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
        rgb1=rgb,
        rgb2=rgb,
        width=16,
        height=16,
    )
    for direction in ([-0.5, 0.6, -0.6], [0.6, -0.3, -0.5], [0.0, -0.5, 0.8]):
        mj.worldbody.add_light(
            type=mujoco.mjtLightType.mjLIGHT_DIRECTIONAL,
            dir=direction,
            diffuse=[0.45, 0.45, 0.45],
            specular=[0.2, 0.2, 0.2],
            castshadow=False,
        )
    add_fruit_assets(mj, world.spec, world.geometry)
    mj.worldbody.add_geom(
        name="fruit",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="fruit",
        material="fruit_skin",
        contype=0,
        conaffinity=0,
    )
    model = mj.compile()
    texture = paint_damage(
        world.geometry,
        world.state.damage.damage,
        world.spec.bruise_rgb,
        world.spec.bruise_visibility,
    )
    tex = model.texture("fruit_skin").id
    adr = model.tex_adr[tex]
    model.tex_data[adr : adr + texture.size] = texture.ravel()
    return model


def _camera_to_world(scene: mujoco.MjvScene) -> np.ndarray:
    """4x4 camera-to-world in OpenGL axes (x right, y up, looking along -z).

    MuJoCo keeps a stereo pair (offset by the model's ipd) and renders mono views from
    their average, so the pose is the pair's mean.
    """
    left, right = scene.camera[0], scene.camera[1]
    forward = 0.5 * (np.array(left.forward) + np.array(right.forward))
    up = 0.5 * (np.array(left.up) + np.array(right.up))
    right_axis = np.cross(forward, up)
    c2w = np.eye(4)
    c2w[:3, 0], c2w[:3, 1], c2w[:3, 2] = right_axis, up, -forward
    c2w[:3, 3] = 0.5 * (np.array(left.pos) + np.array(right.pos))
    return c2w


def bruise_mask(
    depth: np.ndarray,
    fruit: np.ndarray,
    c2w: np.ndarray,
    focal: float,
    state: DamageState,
    tree: cKDTree,
) -> np.ndarray:
    """Pixels whose visible surface point lies on a bruised patch (fruit at the origin)."""
    h, w = depth.shape
    v, u = np.nonzero(fruit)
    d = depth[v, u]
    cam = np.stack([(u + 0.5 - w / 2) / focal * d, -(v + 0.5 - h / 2) / focal * d, -d], axis=1)
    points = cam @ c2w[:3, :3].T + c2w[:3, 3]
    _, patch = tree.query(points)
    mask = np.zeros((h, w), bool)
    mask[v, u] = state.damage[patch] >= BRUISED_AT
    return mask


def render_scan(world: FruitWorld, out: Path, config: ScanConfig, progress: bool = True) -> dict:
    """Render the turntable capture of the world's current fruit into `out`."""
    (out / "images").mkdir(parents=True, exist_ok=True)
    (out / "masks").mkdir(exist_ok=True)
    model = _scan_model(world, config)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    size = config.image_size
    color = mujoco.Renderer(model, size, size)
    depth_r = mujoco.Renderer(model, size, size)
    depth_r.enable_depth_rendering()
    seg_r = mujoco.Renderer(model, size, size)
    seg_r.enable_segmentation_rendering()
    focal = 0.5 * size / np.tan(np.radians(config.fovy_deg) / 2)
    tree = cKDTree(world.geometry.patch_positions)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_FREE
    camera.lookat[:] = 0.0
    camera.distance = config.distance_lengths * world.instance.length
    lo, hi = config.elevation_deg
    frames, images = [], []
    visible_bruise = []
    for i in tqdm(range(config.frames), desc="scan", unit="frame", disable=not progress):
        t = i / config.frames
        camera.azimuth = 360.0 * t
        camera.elevation = -(lo + (hi - lo) * 0.5 * (1 - np.cos(4 * np.pi * t)))
        color.update_scene(data, camera)
        rgb = color.render().copy()
        depth_r.update_scene(data, camera)
        depth = depth_r.render()
        seg_r.update_scene(data, camera)
        fruit = seg_r.render()[..., 0] == model.geom("fruit").id
        c2w = _camera_to_world(color.scene)
        bruise = bruise_mask(depth, fruit, c2w, focal, world.state.damage, tree)
        name = f"{i:05d}"
        Image.fromarray(rgb).save(out / "images" / f"frame_{name}.png")
        Image.fromarray(fruit.astype(np.uint8) * 255).save(out / "masks" / f"fruit_{name}.png")
        Image.fromarray(bruise.astype(np.uint8) * 255).save(out / "masks" / f"bruise_{name}.png")
        images.append(rgb)
        visible_bruise.append(float(bruise.sum() / max(fruit.sum(), 1)))
        frames.append(
            {
                "file_path": f"images/frame_{name}.png",
                "transform_matrix": c2w.tolist(),
                "fruit_mask_path": f"masks/fruit_{name}.png",
                "bruise_mask_path": f"masks/bruise_{name}.png",
            }
        )
    for renderer in (color, depth_r, seg_r):
        renderer.close()
    write_video(out / "video.mp4", images, fps=30)
    transforms = {
        "camera_model": "OPENCV",
        "fl_x": focal,
        "fl_y": focal,
        "cx": size / 2,
        "cy": size / 2,
        "w": size,
        "h": size,
        "k1": 0.0,
        "k2": 0.0,
        "p1": 0.0,
        "p2": 0.0,
        "frames": [{k: f[k] for k in ("file_path", "transform_matrix")} for f in frames],
    }
    (out / "transforms.json").write_text(json.dumps(transforms, indent=1))
    truth = {
        "bruised_surface_pct": 100.0 * world.bruised_fraction(),
        "bruised_at_damage": BRUISED_AT,
        "fruit": asdict(world.instance),
        "units": "metres; the fruit's centre is the world origin",
        "config": asdict(config),
        "frames": [
            {
                "file_path": f["file_path"],
                "fruit_mask_path": f["fruit_mask_path"],
                "bruise_mask_path": f["bruise_mask_path"],
                "visible_bruise_fraction": vb,
            }
            for f, vb in zip(frames, visible_bruise, strict=True)
        ],
    }
    (out / "ground_truth.json").write_text(json.dumps(truth, indent=1))
    return truth


def scan_fruit(
    fruit: str,
    size: str,
    seed: int,
    out: Path,
    grasps: int = 0,
    config: ScanConfig | None = None,
    progress: bool = True,
) -> dict:
    """Draw a fruit (seeded), optionally damage it with `grasps` over-squeezes, scan it
    (`scan_world`)."""
    out = Path(out)
    if grasps < 0:
        raise ValueError(f"grasps must be 0 or more, got {grasps}")
    _check_scan_out(out)  # before the world is built
    config = config or ScanConfig()
    # Damaged with a rigid gripper, as before the jaw became compliant: a compliant jaw
    # cannot press hard enough to leave the few-percent bruises FruitSplat is measured on.
    catalogue = load_catalogue()
    rigid = replace(catalogue.gripper, servo_stiffness_n_per_mm=DAMAGING_SERVO_N_PER_MM)
    env = PickPlaceEnv(
        fruit=fruit,
        size=size,
        image_size=32,
        tactile_size=48,
        catalogue=replace(catalogue, gripper=rigid),
    )
    try:
        env.reset(seed=seed)
        damaging_grasps(env, grasps)
        return scan_world(env.world, out, config, progress)
    finally:
        env.close()


def _check_scan_out(out: Path) -> None:
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out} is a file; a scan writes a folder")
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out} is not empty; scan into a new folder")


def scan_world(
    world: FruitWorld, out: Path, config: ScanConfig | None = None, progress: bool = True
) -> dict:
    """Scan the world's fruit as it is now (e.g. after a policy's regrasps) into ``out``.

    Rendered beside ``out`` and moved into place when complete; an ``out`` that already
    holds files is refused (old and new frames must never mix).
    """
    out = Path(out)
    _check_scan_out(out)
    staging = out.with_name(f".{out.name}.scanning-{os.getpid()}")
    shutil.rmtree(staging, ignore_errors=True)
    staging.mkdir(parents=True)
    try:
        truth = render_scan(world, staging, config or ScanConfig(), progress)
    except BaseException:
        shutil.rmtree(staging, ignore_errors=True)
        raise
    if out.exists():
        out.rmdir()  # empty, checked above
    os.replace(staging, out)
    return truth
