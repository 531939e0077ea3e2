"""Procedural fruit geometry: size, closed mesh, patches, radial lookup, texture, damage."""

from __future__ import annotations

from functools import cache

import mujoco
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dexfruit.sim.catalogue import FruitInstance, load_catalogue, sample_instance
from dexfruit.sim.fruit_geometry import (
    N_PATCHES,
    TEXTURE_SHAPE,
    FruitGeometry,
    generate_fruit,
    paint_damage,
    patch_neighbourhood_weights,
    patches_within,
)

CATALOGUE = load_catalogue()
CASES = [(kind, size) for kind, spec in CATALOGUE.fruits.items() for size in spec.sizes]
IDS = [f"{kind}-{size}" for kind, size in CASES]


@cache
def instance(kind: str, size: str, seed: int = 0) -> FruitInstance:
    return sample_instance(CATALOGUE.fruit(kind), size, np.random.default_rng(seed))


@cache
def fruit(kind: str, size: str, seed: int = 0) -> FruitGeometry:
    return generate_fruit(CATALOGUE.fruit(kind), instance(kind, size, seed))


def caliper_width(points: np.ndarray) -> float:
    angles = np.linspace(0.0, np.pi, 720, endpoint=False)
    proj = points[:, :2] @ np.stack([np.cos(angles), np.sin(angles)])
    return float(np.max(proj.max(axis=0) - proj.min(axis=0)))


def signed_volume(g: FruitGeometry) -> float:
    tri = g.vertices[g.faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def luminance(image: np.ndarray) -> np.ndarray:
    return image.astype(float) @ np.array([0.299, 0.587, 0.114])


@pytest.mark.parametrize(("kind", "size"), CASES, ids=IDS)
def test_dimensions_match_instance(kind: str, size: str) -> None:
    g, inst = fruit(kind, size), instance(kind, size)
    z = g.vertices[:, 2]
    assert z.max() - z.min() == pytest.approx(inst.length, rel=0.03)
    assert caliper_width(g.vertices) == pytest.approx(inst.width, rel=0.03)
    assert abs(z.max() + z.min()) < 0.03 * inst.length  # centred on its long axis
    assert (g.length, g.width) == (inst.length, inst.width)


@pytest.mark.parametrize(("kind", "size"), CASES, ids=IDS)
def test_mesh_is_closed_and_outward(kind: str, size: str) -> None:
    g = fruit(kind, size)
    assert g.vertices.dtype == np.float64 and g.faces.dtype == np.int32
    assert g.faces.min() == 0 and g.faces.max() == len(g.vertices) - 1
    edges = np.concatenate([g.faces[:, [0, 1]], g.faces[:, [1, 2]], g.faces[:, [2, 0]]])
    directed, counts = np.unique(edges, axis=0, return_counts=True)
    assert counts.max() == 1  # consistent winding: each directed edge used once
    undirected, counts = np.unique(np.sort(edges, axis=1), axis=0, return_counts=True)
    assert np.all(counts == 2)  # closed: every edge shared by exactly two faces
    assert len(directed) == 2 * len(undirected)
    volume = signed_volume(g)
    assert volume > 0.0
    assert volume == pytest.approx(g.volume, rel=0.02)


@pytest.mark.parametrize(("kind", "size"), CASES, ids=IDS)
def test_patches(kind: str, size: str) -> None:
    g = fruit(kind, size)
    assert g.patch_positions.shape == (N_PATCHES, 3) and g.patch_normals.shape == (N_PATCHES, 3)
    assert np.all(g.patch_areas > 0.0)
    assert g.patch_areas.sum() == pytest.approx(g.surface_area, rel=0.02)
    assert np.allclose(np.linalg.norm(g.patch_normals, axis=1), 1.0)
    radial = g.patch_positions / np.linalg.norm(g.patch_positions, axis=1, keepdims=True)
    assert np.mean(np.sum(radial * g.patch_normals, axis=1) > 0.0) > 0.97  # outward
    lengths = np.linalg.norm(g.patch_positions, axis=1)
    assert np.allclose(g.radius(radial), lengths, rtol=1e-4)  # on the surface


@pytest.mark.parametrize(("kind", "size"), CASES, ids=IDS)
def test_radius_matches_vertices(kind: str, size: str) -> None:
    g = fruit(kind, size)
    norms = np.linalg.norm(g.vertices, axis=1)
    r = g.radius(g.vertices / norms[:, None])
    assert np.max(np.abs(r / norms - 1.0)) < 0.02
    assert g.radius(np.array([0.0, 0.0, 1.0])).shape == ()  # any leading shape works


@pytest.mark.parametrize(("kind", "size"), CASES, ids=IDS)
def test_texture_layout(kind: str, size: str) -> None:
    g = fruit(kind, size)
    assert g.base_texture.shape == (*TEXTURE_SHAPE, 3) and g.base_texture.dtype == np.uint8
    assert g.texel_patch.shape == TEXTURE_SHAPE and g.texel_patch.dtype == np.int32
    assert g.texel_patch.min() >= 0 and g.texel_patch.max() < N_PATCHES
    assert g.texcoords.dtype == np.float32 and g.face_texcoords.dtype == np.int32
    assert g.texcoords.min() >= 0.0 and g.texcoords.max() <= 1.0
    assert g.face_texcoords.shape == g.faces.shape
    assert g.face_texcoords.max() < len(g.texcoords)


def test_texture_colours_follow_the_catalogue() -> None:
    strawberry = fruit("strawberry", "medium").base_texture.astype(float) / 255.0
    spec = CATALOGUE.fruit("strawberry")
    h = TEXTURE_SHAPE[0]
    top, middle = strawberry[: h // 20], strawberry[h // 3 : 2 * h // 3]
    assert np.median(middle[..., 0]) > 2.0 * np.median(middle[..., 1])  # red body
    assert np.mean(top[..., 1] > top[..., 0]) > 0.5  # green calyx at +z
    seedy = np.linalg.norm(middle - np.asarray(spec.seed_rgb), axis=-1) < 0.15
    assert 0.002 < seedy.mean() < 0.2  # yellow achenes
    blackberry = fruit("blackberry", "medium").base_texture
    assert np.median(luminance(blackberry)) < 60  # dark drupelets


def test_deterministic_per_seed_and_varied_across_seeds() -> None:
    spec = CATALOGUE.fruit("blackberry")
    inst = instance("blackberry", "medium")
    again = generate_fruit(spec, inst)
    first = fruit("blackberry", "medium")
    assert np.array_equal(first.vertices, again.vertices)
    assert np.array_equal(first.base_texture, again.base_texture)
    other = generate_fruit(
        spec, FruitInstance(**{**inst.__dict__, "shape_seed": inst.shape_seed + 1})
    )
    assert not np.allclose(first.vertices, other.vertices)
    assert not np.array_equal(first.base_texture, other.base_texture)


@pytest.mark.parametrize("kind", list(CATALOGUE.fruits))
def test_paint_damage_identity(kind: str) -> None:
    g, spec = fruit(kind, "medium"), CATALOGUE.fruit(kind)
    undamaged = paint_damage(g, np.zeros(N_PATCHES), spec.bruise_rgb, 1.0)
    assert np.array_equal(undamaged, g.base_texture)
    invisible = paint_damage(g, np.ones(N_PATCHES), (0.0, 0.0, 0.0), 0.0)
    assert np.array_equal(invisible, g.base_texture)
    slight = paint_damage(g, np.full(N_PATCHES, 0.1), (0.0, 0.0, 0.0), 1.0)
    assert np.array_equal(slight, g.base_texture)  # below the smoothstep's lower edge


def test_paint_damage_darkens_the_bruise_only() -> None:
    g, spec = fruit("strawberry", "large"), CATALOGUE.fruit("strawberry")
    centre = g.surface_points(np.array([1.0, 0.0, 0.0]))
    idx, dist = patches_within(g, centre, 0.006)
    assert idx.size > 0 and np.all(np.diff(dist) >= 0.0) and dist.max() <= 0.006
    damage = np.zeros(N_PATCHES)
    damage[idx] = 1.0
    painted = paint_damage(g, damage, spec.bruise_rgb, spec.bruise_visibility)
    inside = np.isin(g.texel_patch, idx)
    before, after = luminance(g.base_texture), luminance(painted)
    assert after[inside].mean() < 0.8 * before[inside].mean()
    assert np.array_equal(painted[~inside], g.base_texture[~inside])
    assert np.array_equal(g.base_texture, fruit("strawberry", "large").base_texture)


def test_neighbourhood_weights() -> None:
    g = fruit("tomato", "medium")
    points = g.surface_points(np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0]]))
    w = patch_neighbourhood_weights(g, points, 0.004)
    assert w.shape == (2, N_PATCHES)
    assert np.allclose(w.sum(axis=1), 1.0) and np.all(w >= 0.0)
    near, _ = patches_within(g, points[0], 0.004)
    assert set(np.flatnonzero(w[0])) == set(near)
    lone = patch_neighbourhood_weights(g, points[:1], 0.0)  # nothing in range: nearest patch
    assert np.count_nonzero(lone) == 1 and lone.max() == 1.0


def test_mujoco_compiles_and_steps() -> None:
    g, spec = fruit("strawberry", "small"), CATALOGUE.fruit("strawberry")
    mj = mujoco.MjSpec()
    height, width = g.base_texture.shape[:2]
    mj.add_texture(
        name="skin",
        type=mujoco.mjtTexture.mjTEXTURE_2D,
        width=width,
        height=height,
        nchannel=3,
        data=g.base_texture.ravel(),
    )
    material = mj.add_material(name="skin", specular=spec.specular, shininess=spec.shininess)
    material.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "skin"
    mj.add_mesh(
        name="fruit",
        uservert=g.vertices.ravel().tolist(),
        userface=g.faces.ravel().tolist(),
        usertexcoord=g.texcoords.ravel().tolist(),
        userfacetexcoord=g.face_texcoords.ravel().tolist(),
    )
    mj.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.2, 0.2, 0.01])
    body = mj.worldbody.add_body(pos=[0.0, 0.0, 0.05])
    body.add_freejoint()
    body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname="fruit", material="skin", mass=0.008)
    model = mj.compile()
    assert model.nmesh == 1 and model.ntex == 1
    assert model.mesh_texcoordnum[0] > 0
    adr = model.tex_adr[0]
    assert np.array_equal(model.tex_data[adr : adr + g.base_texture.size], g.base_texture.ravel())
    data = mujoco.MjData(model)
    for _ in range(200):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))
    assert data.qpos[2] < 0.05  # it falls onto the plane


@settings(max_examples=60, deadline=None)
@given(
    case=st.sampled_from(CASES),
    v=st.tuples(*[st.floats(-1.0, 1.0, allow_nan=False) for _ in range(3)]).filter(
        lambda t: np.linalg.norm(t) > 1e-3
    ),
)
def test_radius_positive_and_bounded(case: tuple[str, str], v: tuple[float, float, float]) -> None:
    g = fruit(*case)
    d = np.asarray(v) / np.linalg.norm(v)
    r = float(g.radius(d[None])[0])
    half_diagonal = np.sqrt((g.length / 2) ** 2 + 2 * (g.width / 2) ** 2)
    assert 0.2 * min(g.width, g.length) < r <= 1.02 * half_diagonal
