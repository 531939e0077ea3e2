"""Build the MuJoCo model of the pick-and-place scene around one fruit instance.

The static scene (table, squares, pedestal, gripper, cameras) is the MJCF file
`assets/scene.xml`; this module adds the fruit (procedural mesh, texture, mass)
and the two dome-fruit contact pairs whose compliance comes from the catalogue.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources

import mujoco
import numpy as np

from dexfruit.sim.catalogue import Catalogue, FruitInstance, FruitSpec
from dexfruit.sim.fruit_geometry import FruitGeometry
from dexfruit.tactile import SENSORS

SCENE_XML = resources.files("dexfruit.sim").joinpath("assets/scene.xml")


def _goal_region() -> tuple[np.ndarray, float]:
    """Centre (x, y) and half side of the goal square, read from the scene file, its one home."""
    geom = ET.fromstring(SCENE_XML.read_text()).find(".//geom[@name='goal_square']")
    centre = np.array(geom.get("pos").split(), dtype=np.float64)[:2]
    return centre, float(geom.get("size").split()[0])


GOAL_CENTER, GOAL_HALF_SIZE = _goal_region()
#: Where the fruit is dropped from at reset: above the pedestal's cradle, which
#: tops out at z = 0.035 m.
CRADLE_TOP = 0.035
#: Impedance of the dome-fruit contacts (MuJoCo solimp d). With d fixed, a static
#: contact's stiffness is k_mj * m_eff * d / (1 - d) (MuJoCo's soft-constraint
#: equilibrium), which lets us set it in N/mm from the catalogue.
CONTACT_IMPEDANCE = 0.99
#: The dome-fruit pairs share the fruit, so each sees a little less than the fruit's
#: mass. Measured once on the real scene (tests/test_physics.py checks the result):
#: the compliance MuJoCo produces is within a few percent of the catalogue's.
PAIR_MASS_FACTOR = 0.82
#: Time constant of the dome-fruit friction constraints (s); twice the physics step.
FRICTION_TIMECONST = 0.002


@dataclass(frozen=True)
class SceneHandles:
    """Indices into the compiled model, so step code never looks names up."""

    fruit_body: int
    fruit_geom: int
    fruit_qpos: int
    fruit_qvel: int
    fruit_texture: int
    hand_body: int
    wrist_mocap: int
    jaw_actuator: int
    jaw_qpos: int
    tcp_site: int
    sensor_sites: tuple[int, int]
    dome_geoms: tuple[int, int]
    pairs: tuple[int, int]
    static_geoms: frozenset[int]
    table_geom: int
    pedestal_body: int


def series_stiffness(*stiffnesses_n_per_mm: float) -> float:
    """Springs that deform in series under one fingertip (fruit, gel dome, jaw servo), N/mm."""
    return 1.0 / sum(1.0 / k for k in stiffnesses_n_per_mm)


def pair_solref(stiffness_n_per_mm: float, fruit_mass: float) -> tuple[float, float]:
    """MuJoCo direct solref (-k, -b) giving a critically damped contact of that stiffness."""
    d = CONTACT_IMPEDANCE
    m_eff = PAIR_MASS_FACTOR * fruit_mass
    k = stiffness_n_per_mm * 1e3 * (1.0 - d) / (d * m_eff)
    omega = np.sqrt(k * d / (1.0 - d))
    b = 2.0 * omega * (1.0 - d) / d
    return -k, -b


def _scene_spec() -> mujoco.MjSpec:
    xml = SCENE_XML.read_text()
    return mujoco.MjSpec.from_string(xml)


def add_fruit_assets(mj: mujoco.MjSpec, spec: FruitSpec, geometry: FruitGeometry) -> None:
    """Add the fruit's texture "fruit_skin", its material and its mesh "fruit" to a spec."""
    height, width = geometry.base_texture.shape[:2]
    mj.add_texture(
        name="fruit_skin",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        width=width,
        height=height,
        nchannel=3,
        data=geometry.base_texture.ravel().tolist(),
    )
    material = mj.add_material(
        name="fruit_skin",
        specular=spec.specular,
        shininess=spec.shininess,
        reflectance=0.0,
    )
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "fruit_skin"
    mj.add_mesh(
        name="fruit",
        uservert=geometry.vertices.astype(np.float32).ravel().tolist(),
        userface=geometry.faces.ravel().tolist(),
        usertexcoord=geometry.texcoords.ravel().tolist(),
        userfacetexcoord=geometry.face_texcoords.ravel().tolist(),
        # Collisions use the convex hull; 256 hull vertices keep it within ~0.2 mm of the
        # surface the tactile images see, at a fraction of a full hull's collision cost.
        maxhullvert=256,
    )


def build_scene(
    catalogue: Catalogue,
    spec: FruitSpec,
    instance: FruitInstance,
    geometry: FruitGeometry,
) -> tuple[mujoco.MjModel, SceneHandles]:
    """Compile the scene with this fruit on the pedestal; returns the model and its handles."""
    mj = _scene_spec()
    gripper = catalogue.gripper
    jaw = mj.actuator("jaw")
    # One actuator drives both coupled fingers, so a squeeze splits its force between
    # them: twice the per-finger stiffness gives each finger the catalogue's.
    kp = 2.0 * gripper.servo_stiffness_n_per_mm * 1e3
    jaw.gainprm[0] = kp
    jaw.biasprm[1] = -kp
    jaw.forcerange = [-gripper.max_force_n, gripper.max_force_n]

    add_fruit_assets(mj, spec, geometry)
    start_z = CRADLE_TOP - float(geometry.vertices[:, 2].min()) + 0.001
    body = mj.worldbody.add_body(name="fruit", pos=[0.0, 0.0, start_z])
    body.add_freejoint(name="fruit_free")
    body.add_geom(
        name="fruit",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="fruit",
        material="fruit_skin",
        mass=instance.mass,
        contype=1,
        conaffinity=1,
        # Rolling friction: a real berry set down on its side stops within a few mm; a
        # frictionless convex hull would roll off the goal.
        condim=6,
        friction=[0.8, 0.01, 0.004],
        # Fruit landing on the table: soft and well damped, so fruit do not bounce.
        solref=[0.01, 1.2],
    )
    k_series = series_stiffness(spec.stiffness_n_per_mm, catalogue.sensor.gel_stiffness_n_per_mm)
    for side in SENSORS:
        pair = mj.add_pair(name=f"{side}_fruit", geomname1=f"{side}_dome", geomname2="fruit")
        pair.condim = 4
        pair.friction = [spec.friction, spec.friction, 0.002, 0.0001, 0.0001]
        pair.solref = list(pair_solref(k_series, instance.mass))
        pair.solimp = [CONTACT_IMPEDANCE, CONTACT_IMPEDANCE, 0.001, 0.5, 2.0]
        # Friction is stiff although the normal is compliant: with the normal's softness
        # a held fruit would creep out of the grip (a soft-constraint artefact).
        pair.solreffriction = [2.0 * FRICTION_TIMECONST, 1.0]
    model = mj.compile()

    def geom(name: str) -> int:
        return model.geom(name).id

    static = frozenset(
        geom(n) for n in ("table", "pedestal_post", "cradle_0", "cradle_1", "cradle_2")
    )
    fruit_joint = model.joint("fruit_free")
    handles = SceneHandles(
        fruit_body=model.body("fruit").id,
        fruit_geom=geom("fruit"),
        fruit_qpos=int(fruit_joint.qposadr[0]),
        fruit_qvel=int(fruit_joint.dofadr[0]),
        fruit_texture=model.texture("fruit_skin").id,
        hand_body=model.body("hand").id,
        wrist_mocap=int(model.body("wrist_target").mocapid[0]),
        jaw_actuator=model.actuator("jaw").id,
        jaw_qpos=int(model.joint("left_slide").qposadr[0]),
        tcp_site=model.site("tcp").id,
        sensor_sites=tuple(model.site(f"{s}_sensor").id for s in SENSORS),
        dome_geoms=tuple(geom(f"{s}_dome") for s in SENSORS),
        pairs=tuple(model.pair(f"{s}_fruit").id for s in SENSORS),
        static_geoms=static,
        table_geom=geom("table"),
        pedestal_body=model.body("pedestal").id,
    )
    return model, handles
