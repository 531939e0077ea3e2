"""The fruit world: MuJoCo physics, fruit damage, DenseTact images and the wrist camera.

`FruitWorld` owns one compiled scene (rebuilt whenever a new fruit instance is
loaded) and advances it one control period at a time. Everything an episode changes is
one `WorldState` (MuJoCo's model/data split, one level up): `snapshot()` copies it and
`restore()` puts it back; `place` starts a new episode and keeps only the fruit's damage,
which is how a handled fruit carries its bruises to its next grasp. The gymnasium
wrapper in `env.py` adds spaces, validation and episode bookkeeping on top.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from dexfruit.rotations import matrix_to_rot6d
from dexfruit.sim import damage as dmg
from dexfruit.sim.catalogue import (
    Catalogue,
    FruitInstance,
    FruitSpec,
    load_catalogue,
    sample_instance,
)
from dexfruit.sim.config import WorldConfig
from dexfruit.sim.densetact import DenseTactConfig, DenseTactSensor, load_config
from dexfruit.sim.fruit_geometry import (
    FruitGeometry,
    generate_fruit,
    paint_damage,
    patch_neighbourhood_weights,
)
from dexfruit.sim.probe import widest_z
from dexfruit.sim.scene import (
    GOAL_CENTER,
    GOAL_HALF_SIZE,
    build_scene,
    pair_solref,
    series_stiffness,
)
from dexfruit.tactile import SENSORS

#: Jaw joint travel per finger (m): 0 = open (84 mm between the domes), 0.042 = closed.
JAW_TRAVEL = 0.042
#: Default start of the tool centre point, ~20 cm from the fruit (paper Section V-A).
START_POSITION = np.array([-0.12, 0.0, 0.19])
#: Top-down tool orientation: tool z (approach) points down, tool y along world -y.
TOP_DOWN = np.diag([1.0, -1.0, -1.0])
#: Workspace box for the tool centre point; commands outside are clipped to it. The
#: lower z bound keeps the domes (12.5 mm) off the table.
WORKSPACE_LOW = np.array([-0.25, -0.2, 0.014])
WORKSPACE_HIGH = np.array([0.35, 0.2, 0.35])


@dataclass
class ContactReading:
    """Normal force (N) of one fingertip on the fruit and where it acts (fruit frame)."""

    force: float = 0.0
    point: np.ndarray = field(default_factory=lambda: np.zeros(3))


@dataclass
class WorldState:
    """What an episode changes, apart from the compiled scene."""

    fruit: FruitInstance
    """The fruit this state belongs to (the scene is built from it)."""
    data: mujoco.MjData
    """MuJoCo's state of the scene: bodies, jaw, wrist target, time."""
    damage: dmg.DamageState
    """The fruit's damage; the one part `place` keeps for the fruit's next episode."""
    sensor_rngs: tuple[np.random.Generator, ...]
    """Each DenseTact sensor's noise stream."""
    references: tuple[np.ndarray, ...] = ()
    """Each sensor's undeformed frame of this episode."""
    pedestal_offset: np.ndarray = field(default_factory=lambda: np.zeros(2))
    wrist_velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    pair_stiffness: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """Fruit stiffness (N/mm) under each dome, from the damage there."""
    max_forces: np.ndarray = field(default_factory=lambda: np.zeros(2))
    """Largest normal force (N) of each finger on the fruit this episode."""
    dropped: bool = False
    """The fruit touched the table off the goal."""

    def copy(self) -> WorldState:
        return WorldState(
            self.fruit,
            copy.copy(self.data),
            dmg.DamageState(self.damage.damage.copy(), self.damage.softening.copy()),
            tuple(copy.deepcopy(rng) for rng in self.sensor_rngs),
            tuple(ref.copy() for ref in self.references),
            self.pedestal_offset.copy(),
            self.wrist_velocity.copy(),
            self.pair_stiffness.copy(),
            self.max_forces.copy(),
            self.dropped,
        )


class FruitWorld:
    """MuJoCo scene + fruit damage + tactile and camera rendering, stepped at control rate."""

    def __init__(self, config: WorldConfig | None = None, catalogue: Catalogue | None = None):
        self.config = config or WorldConfig()
        self.catalogue = catalogue or load_catalogue(self.config.catalogue_path)
        path = self.config.tactile_config  # both fingers' sensors use this synthesis
        self.tactile = replace(
            load_config(path) if path is not None else DenseTactConfig(),
            resolution=self.config.tactile_size,
            dome_radius=self.catalogue.sensor.dome_radius,
        )
        self.model: mujoco.MjModel | None = None
        self.state: WorldState | None = None
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._texture_dirty: set[tuple[int, int]] = set()

    # ------------------------------------------------------------------ fruit --
    def load_fruit(self, kind: str, size: str, rng: np.random.Generator) -> FruitInstance:
        """Draw a new fruit instance, build its scene, and start it undamaged."""
        spec = self.catalogue.fruit(kind)
        instance = sample_instance(spec, size, rng)
        self._install(spec, instance, generate_fruit(spec, instance))
        self.sensors = tuple(
            DenseTactSensor(self.tactile, rng=int(rng.integers(2**31))) for _ in SENSORS
        )
        self.state = WorldState(
            instance,
            mujoco.MjData(self.model),
            dmg.DamageState.fresh(len(self.geometry.patch_areas)),
            tuple(sensor.rng for sensor in self.sensors),
        )
        return instance

    @property
    def data(self) -> mujoco.MjData:
        """MuJoCo's data of the current episode (part of `state`)."""
        return self.state.data

    def snapshot(self) -> WorldState:
        """A copy of everything the episode has changed, for `restore`."""
        return self.state.copy()

    def restore(self, snapshot: WorldState) -> None:
        """Put the world back to ``snapshot`` of this fruit: stepping on from here repeats
        what followed the snapshot, observations and damage alike."""
        if snapshot.fruit != self.instance:
            raise ValueError(
                f"the snapshot is of another fruit ({snapshot.fruit}); this world holds "
                f"{self.instance}"
            )
        self.state = snapshot.copy()
        for sensor, rng in zip(self.sensors, self.state.sensor_rngs, strict=True):
            sensor.rng = rng
        self.model.body_pos[self.handles.pedestal_body, :2] = self.state.pedestal_offset
        self._set_pair_solref()
        mujoco.mj_forward(self.model, self.state.data)
        self._painted_damage = np.full_like(self._painted_damage, np.inf)  # repaint

    def _install(self, spec: FruitSpec, instance: FruitInstance, geometry: FruitGeometry) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
        self.spec, self.instance, self.geometry = spec, instance, geometry
        self.model, self.handles = build_scene(self.catalogue, spec, instance, geometry)
        self.dt = self.model.opt.timestep
        self.substeps = max(1, round(1.0 / (self.config.control_hz * self.dt)))
        self._fruit_radius = float(np.linalg.norm(geometry.vertices, axis=1).max())
        self._painted_damage = np.zeros(len(geometry.patch_areas))
        self._widest_z = widest_z(geometry)

    def place(self, rng: np.random.Generator, randomize_start: bool = True) -> None:
        """Put the fruit on the pedestal (random yaw) and the open gripper at its start."""
        m, d, h = self.model, self.data, self.handles
        mujoco.mj_resetData(m, d)
        yaw = rng.uniform(-np.pi, np.pi)
        d.qpos[h.fruit_qpos + 3 : h.fruit_qpos + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        spread = self.config.start_spread
        # Drawn only when asked for, so the default world's random stream is unchanged.
        offset = rng.uniform(-spread, spread, 2) if spread > 0 else np.zeros(2)
        m.body_pos[h.pedestal_body, :2] = offset
        self.state.pedestal_offset = offset
        d.qpos[h.fruit_qpos : h.fruit_qpos + 2] = m.qpos0[h.fruit_qpos : h.fruit_qpos + 2] + offset
        start = START_POSITION.copy()
        start_rot = TOP_DOWN
        if randomize_start:
            start += rng.uniform([-0.03, -0.04, -0.02], [0.03, 0.04, 0.03])
            a = rng.uniform(-0.2, 0.2)
            yaw_rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
            start_rot = yaw_rot @ TOP_DOWN
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, start_rot.ravel())
        hand_qpos = m.jnt_qposadr[m.body_jntadr[h.hand_body]]
        d.qpos[hand_qpos : hand_qpos + 3] = start
        d.qpos[hand_qpos + 3 : hand_qpos + 7] = quat
        d.mocap_pos[h.wrist_mocap] = start
        d.mocap_quat[h.wrist_mocap] = quat
        self.state.wrist_velocity = np.zeros(3)
        d.ctrl[h.jaw_actuator] = 0.0
        mujoco.mj_forward(m, d)
        for _ in range(int(0.4 / self.dt)):  # let the fruit settle into the cradle
            mujoco.mj_step(m, d)
        d.time = 0.0
        self._update_pair_stiffness()
        self.state.references = tuple(s.reference_frame() for s in self.sensors)
        self.state.dropped = False
        self.state.max_forces = np.zeros(2)

    # ------------------------------------------------------------------ step --
    def step(self, position: np.ndarray, rotation: np.ndarray, gripper: float) -> None:
        """Advance one control period towards a wrist target and jaw closure in [0, 1]."""
        m, d, h = self.model, self.data, self.handles
        period = self.substeps * self.dt
        start_pos = d.mocap_pos[h.wrist_mocap].copy()
        start_quat = d.mocap_quat[h.wrist_mocap].copy()
        target_quat = np.zeros(4)
        mujoco.mju_mat2Quat(target_quat, np.ascontiguousarray(rotation).ravel())
        omega = np.zeros(3)
        mujoco.mju_subQuat(omega, target_quat, start_quat)
        angle = float(np.linalg.norm(omega))
        max_turn = self.config.max_angular_speed * period
        if angle > max_turn:
            omega *= max_turn / angle
        # The whole period's wrist and jaw set-points, computed up front (the substep loop
        # is the simulator's hot path).
        n = self.substeps
        fractions = np.arange(1, n + 1) / n
        positions = self._wrist_path(start_pos, position, fractions, period)
        quats = np.repeat(start_quat[None], n, axis=0)
        if angle > 0.0:
            for k in range(n):
                mujoco.mju_quatIntegrate(quats[k], omega, fractions[k])
        ctrl0 = float(d.ctrl[h.jaw_actuator])
        jaw_step = 0.5 * self.catalogue.gripper.max_speed * self.dt
        jaw = ctrl0 + np.clip(JAW_TRAVEL * float(gripper) - ctrl0, -jaw_step * n, jaw_step * n)
        ctrls = ctrl0 + np.minimum(np.arange(1, n + 1) * jaw_step, abs(jaw - ctrl0)) * np.sign(
            jaw - ctrl0
        )
        v = d.qvel[h.fruit_qvel : h.fruit_qvel + 3]
        impact_speed2 = self.spec.impact_speed_threshold**2
        damage_every = self.config.damage_every
        for k in range(n):
            d.mocap_pos[h.wrist_mocap] = positions[k]
            d.mocap_quat[h.wrist_mocap] = quats[k]
            d.ctrl[h.jaw_actuator] = ctrls[k]
            speed2 = v[0] * v[0] + v[1] * v[1] + v[2] * v[2]
            mujoco.mj_step(m, d)
            if speed2 > impact_speed2:
                self._apply_impacts(float(np.sqrt(speed2)))
            if (k + 1) % damage_every == 0:
                self._apply_squeeze(damage_every * self.dt)
        self._update_pair_stiffness()
        if self._touches_table_off_goal():
            self.state.dropped = True

    def _wrist_path(
        self, start: np.ndarray, target: np.ndarray, fractions: np.ndarray, period: float
    ) -> np.ndarray:
        """Substep positions towards the target under the arm's speed and acceleration limits.

        A trapezoidal follower, as an arm's online trajectory generator: the speed ramps
        up and down at `max_linear_accel` (no jerk that would shake a fruit loose), is
        capped at `max_linear_speed` and at what still stops at the target.
        """
        c = self.config
        delta = target - start
        dist = float(np.linalg.norm(delta))
        v_prev = self.state.wrist_velocity
        speed = min(c.max_linear_speed, np.sqrt(2.0 * c.max_linear_accel * dist))
        v_goal = delta * (speed / dist) if dist > 1e-9 else np.zeros(3)
        dv = v_goal - v_prev
        max_dv = c.max_linear_accel * period
        if np.linalg.norm(dv) > max_dv:
            dv *= max_dv / np.linalg.norm(dv)
        v_new = v_prev + dv
        velocities = v_prev + fractions[:, None] * dv
        positions = start + np.cumsum(velocities, axis=0) * (period / len(fractions))
        if np.linalg.norm(positions[-1] - start) >= dist:  # arrives within this period
            positions = start + np.minimum(fractions, 1.0)[:, None] * delta
            v_new = np.zeros(3)
        self.state.wrist_velocity = v_new
        return positions

    def _fruit_frame(self) -> tuple[np.ndarray, np.ndarray]:
        h = self.handles
        return self.data.xpos[h.fruit_body].copy(), self.data.xmat[h.fruit_body].reshape(3, 3)

    def contact_readings(self) -> tuple[ContactReading, ContactReading]:
        """Per-finger normal force on the fruit, summed over that dome's contacts."""
        m, d, h = self.model, self.data, self.handles
        readings = (ContactReading(), ContactReading())
        pos, rot = self._fruit_frame()
        wrench = np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            if h.fruit_geom not in (c.geom1, c.geom2):
                continue
            for side, dome in enumerate(h.dome_geoms):
                if dome in (c.geom1, c.geom2):
                    mujoco.mj_contactForce(m, d, i, wrench)
                    r = readings[side]
                    total = r.force + wrench[0]
                    local = rot.T @ (c.pos - pos)
                    r.point = (r.point * r.force + local * wrench[0]) / max(total, 1e-12)
                    r.force = total
        return readings

    def _apply_squeeze(self, dt: float) -> None:
        modulus = self.spec.contact_modulus_kpa * 1e3
        r_dome = self.catalogue.sensor.dome_radius
        r_fruit = 0.5 * self.instance.width
        radius_eff = 1.0 / (1.0 / r_dome + 1.0 / r_fruit)
        readings = self.contact_readings()
        for side, reading in enumerate(readings):
            self.state.max_forces[side] = max(self.state.max_forces[side], reading.force)
            if reading.force <= 0.0:
                continue
            # MuJoCo's contact point lies midway through the overlap, within a fraction of a
            # millimetre of the surface: close enough to centre the Hertz patch on.
            pressure = dmg.patch_pressure(
                self.geometry.patch_positions,
                reading.point,
                reading.force,
                radius_eff,
                modulus,
                min_pressure=self.spec.plastic_pressure_kpa * 1e3,
            )
            self.state.damage = dmg.apply_contact(self.state.damage, pressure, self.spec, dt)

    def _project_to_surface(self, point: np.ndarray) -> np.ndarray:
        direction = point / max(np.linalg.norm(point), 1e-9)
        return direction * self.geometry.radius(direction[None])[0]

    def _apply_impacts(self, speed: float) -> None:
        d, h = self.data, self.handles
        pos, rot = self._fruit_frame()
        radius = 0.35 * self.instance.width
        for i in range(d.ncon):
            c = d.contact[i]
            other = c.geom2 if c.geom1 == h.fruit_geom else c.geom1
            if h.fruit_geom not in (c.geom1, c.geom2) or other not in h.static_geoms:
                continue
            if c.dist < -0.0015:  # not a new touch: already pressed in
                continue
            point = self._project_to_surface(rot.T @ (c.pos - pos))
            self.state.damage = dmg.apply_impact(
                self.state.damage, self.geometry.patch_positions, point, speed, self.spec, radius
            )

    def _update_pair_stiffness(self) -> None:
        """Give each dome-fruit contact the fruit's current (damaged) stiffness there."""
        d, h = self.data, self.handles
        if not self.state.damage.softening.any():  # untouched tissue: the catalogue value
            self.state.pair_stiffness = np.full(2, self.spec.stiffness_n_per_mm)
        else:
            pos, rot = self._fruit_frame()
            points = [
                self._project_to_surface(rot.T @ (d.site_xpos[site] - pos))
                for site in h.sensor_sites
            ]
            weights = patch_neighbourhood_weights(
                self.geometry, np.array(points), self.spec.damage_spread
            )
            self.state.pair_stiffness = dmg.local_stiffness(self.state.damage, weights, self.spec)
        self._set_pair_solref()

    def _set_pair_solref(self) -> None:
        gel = self.catalogue.sensor.gel_stiffness_n_per_mm
        for pair, k_fruit in zip(self.handles.pairs, self.state.pair_stiffness, strict=True):
            self.model.pair_solref[pair] = pair_solref(
                series_stiffness(k_fruit, gel), self.instance.mass
            )

    def _touches_table_off_goal(self) -> bool:
        d, h = self.data, self.handles
        pos, _ = self._fruit_frame()
        if pos[2] < -0.05:
            return True
        on_goal = bool(np.all(np.abs(pos[:2] - GOAL_CENTER) <= GOAL_HALF_SIZE))
        for i in range(d.ncon):
            c = d.contact[i]
            if h.fruit_geom in (c.geom1, c.geom2) and h.table_geom in (c.geom1, c.geom2):
                return not on_goal
        return False

    # --------------------------------------------------------------- sensing --
    def pose(self) -> np.ndarray:
        """10-D measured pose: tool xyz, 6-D rotation (rows), jaw closure in [0, 1]."""
        d, h = self.data, self.handles
        rot = d.site_xmat[h.tcp_site].reshape(3, 3)
        closure = float(np.clip(d.qpos[h.jaw_qpos] / JAW_TRAVEL, 0.0, 1.0))
        return np.concatenate([d.site_xpos[h.tcp_site], matrix_to_rot6d(rot), [closure]])

    def tactile_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """The two DenseTact images, rendered from the gel indentation by the fruit."""
        return tuple(
            sensor.frame(self._indentation(side, sensor))
            for side, sensor in enumerate(self.sensors)
        )

    def _indentation(self, side: int, sensor: DenseTactSensor) -> np.ndarray:
        d, h = self.data, self.handles
        site = h.sensor_sites[side]
        pos, rot = self._fruit_frame()
        origin = d.site_xpos[site]
        n = self.config.tactile_size
        if np.linalg.norm(origin - pos) > self.catalogue.sensor.dome_radius + self._fruit_radius:
            return np.zeros((n, n))
        geometry = sensor.geometry
        site_rot = d.site_xmat[site].reshape(3, 3)
        points = geometry.points[geometry.mask]
        local = (points @ site_rot.T + origin - pos) @ rot
        rho = np.linalg.norm(local, axis=1)
        overlap = self.geometry.radius(local / rho[:, None]) - rho
        k_fruit = self.state.pair_stiffness[side]
        gel_share = k_fruit / (k_fruit + self.catalogue.sensor.gel_stiffness_n_per_mm)
        indentation = np.zeros((n, n))
        indentation[geometry.mask] = gel_share * np.clip(overlap, 0.0, None)
        return indentation

    def render(self, camera: str = "wrist", size: tuple[int, int] | None = None) -> np.ndarray:
        """RGB image (H, W, 3) uint8 from a named camera, showing the fruit's bruises."""
        width, height = size or (self.config.image_size, self.config.image_size)
        key = (width, height)
        renderer = self._renderers.get(key)
        if renderer is None:
            renderer = mujoco.Renderer(self.model, height=height, width=width)
            self._renderers[key] = renderer
            self._texture_dirty.add(key)
        self._refresh_texture()
        if key in self._texture_dirty:
            mujoco.mjr_uploadTexture(self.model, renderer._mjr_context, self.handles.fruit_texture)
            self._texture_dirty.discard(key)
        renderer.update_scene(self.data, camera=camera)
        return renderer.render()

    def _refresh_texture(self) -> None:
        if self.spec.bruise_visibility <= 0.0:
            return
        damage = self.state.damage.damage
        if np.max(np.abs(damage - self._painted_damage), initial=0.0) < 0.02:
            return
        texture = paint_damage(
            self.geometry, damage, self.spec.bruise_rgb, self.spec.bruise_visibility
        )
        m, tex = self.model, self.handles.fruit_texture
        adr, size = m.tex_adr[tex], m.tex_width[tex] * m.tex_height[tex] * m.tex_nchannel[tex]
        m.tex_data[adr : adr + size] = texture.ravel()
        self._painted_damage = damage.copy()
        self._texture_dirty.update(self._renderers)

    # -------------------------------------------------------------- probing --
    def fruit_position(self) -> np.ndarray:
        return self._fruit_frame()[0]

    def fruit_bottom(self) -> float:
        """World height of the fruit's lowest point."""
        pos, rot = self._fruit_frame()
        return float(pos[2] + (self.geometry.vertices @ rot[2]).min())

    def grasp_point(self) -> np.ndarray:
        """World position of the centre of the fruit's widest section, where it is gripped."""
        pos, rot = self._fruit_frame()
        return pos + rot @ np.array([0.0, 0.0, self._widest_z])

    def bruised_fraction(self) -> float:
        return self.state.damage.bruised_fraction(self.geometry.patch_areas)

    def close(self) -> None:
        for renderer in self._renderers.values():
            renderer.close()
        self._renderers.clear()
