"""The compiled-once table-top scene: collision sees only the switched-on object variants."""

from __future__ import annotations

import numpy as np

import mrest.envs  # noqa: F401  (sets MUJOCO_GL before mujoco is first imported)
from mrest.envs.robot.panda import Q_HOME
from mrest.envs.scene import VARIANTS, TableTopScene
from mrest.envs.suites.coarse_tasks import sample_episode


def _contacts(d) -> list[tuple]:
    c = d.contact
    return [(tuple(c.geom[k]), c.dist[k], tuple(c.pos[k]), tuple(c.frame[k]))
            for k in range(d.ncon)]


def test_each_used_slot_collides_with_its_variant_geoms_only():
    scene = TableTopScene()
    ep = sample_episode(np.random.default_rng(4), "train", ("pick_place",), (3, 3))
    scene.configure(list(ep.placements), dict(ep.receptacles))
    m = scene.model
    for i, p in enumerate(scene.active):
        b = scene.slot_body[i]
        ids = scene._geoms[(i, VARIANTS.index((p.obj.category, p.obj.size)))]
        assert m.body_geomadr[b] == ids[0] and m.body_geomnum[b] == len(ids)
        assert m.body_contype[b] and m.body_bvhadr[b] == -1
    for i in range(len(scene.active), scene.n_slots):  # parked: no collisions at all
        assert m.body_contype[scene.slot_body[i]] == 0


def test_restricted_collision_finds_the_same_contacts_as_mujocos_default():
    # The arm, left without torques, collapses onto the table and the objects: many contacts
    # of every kind (object-table, object-object, hand-object). At each sampled state the
    # all-pairs path over the switched-on geoms and MuJoCo's mid phase over every geom must
    # find the same contacts, in the same order.
    import mujoco

    fast, full = TableTopScene(), TableTopScene(variant_collision_only=False)
    ep = sample_episode(np.random.default_rng(0), "heldout-geometry", ("pick_place",), (5, 5))
    for s in (fast, full):
        s.configure(list(ep.placements), dict(ep.receptacles))
        s.data.qpos[:7] = Q_HOME
    m, d = fast.model, fast.data
    slot_contacts = 0
    for step in range(1200):
        mujoco.mj_step(m, d)
        if step % 40:
            continue
        mujoco.mj_copyData(full.data, m, d)  # same sizes; sleep state included
        mujoco.mj_forward(full.model, full.data)
        mujoco.mj_forward(m, d)
        assert _contacts(d) == _contacts(full.data), step
        owners = m.geom_bodyid[d.contact.geom[: d.ncon]]
        slot_contacts += int(np.isin(owners, fast.slot_body).any(axis=1).sum())
    assert slot_contacts > 50


def test_the_static_camera_never_sees_the_floor():
    # The floor is drawn for the wrist camera only (WRIST_ONLY_GROUP): the table hides it from
    # the static camera, so showing it there changes no pixel.
    import mujoco

    from mrest.envs.scene import WRIST_ONLY_GROUP
    from mrest.envs.suites.coarse import CoarseEnv

    env = CoarseEnv(render_size=128)
    try:
        env.reset(seed=2)
        sim = env.sim
        sim.render_camera("third_person", 128, 128)  # builds the renderer
        view = [("third_person", 128, 128)]
        without = sim._renderer.render_many(sim.data, view)[0]
        with_floor = sim._renderer.render_many(
            sim.data, view, show_groups={"third_person": (WRIST_ONLY_GROUP,)})[0]
        np.testing.assert_array_equal(without, with_floor)
        floor = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
        assert sim.model.geom_group[floor] == WRIST_ONLY_GROUP
    finally:
        env.close()
