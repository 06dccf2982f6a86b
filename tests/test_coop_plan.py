"""Prioritised planning of both robots (casp_twin/procedure/sync.py): the common-instant
densification, seeded start/goal pairs planned and re-checked by FCL's plain distance on every
pair (no bounds, the reference path of the collision module), and a known collision found."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from casp_twin.models.cell import load_cell

CELL = Path(__file__).resolve().parents[1] / "scenes" / "dual_cell.yaml"


@pytest.fixture(scope="module")
def world():
    from casp_twin.engines.collision import CollisionWorld
    from casp_twin.placement.search import _cached_robot

    cell = load_cell(CELL)
    robots = {pl.name: _cached_robot(pl) for pl in cell.robots}
    return cell, CollisionWorld.from_cell(cell, robots, margin=0.02)


def test_sync_checkpoints_common_fraction():
    """Between consecutive samples both robots advance by the same fraction, no joint of
    either by more than 1 deg; every input sample is kept."""
    from casp_twin.procedure.sync import sync_checkpoints

    rng = np.random.default_rng(3)
    Qa = np.cumsum(rng.normal(0, 0.03, (20, 6)), axis=0)
    Qb = np.cumsum(rng.normal(0, 0.01, (20, 6)), axis=0)
    Da, Db, k = sync_checkpoints(Qa, Qb)
    assert np.abs(np.diff(Da, axis=0)).max() <= math.radians(1) + 1e-12
    assert np.abs(np.diff(Db, axis=0)).max() <= math.radians(1) + 1e-12
    for i in range(20):
        j = np.flatnonzero(np.all(np.isclose(Da, Qa[i], atol=1e-12), axis=1))
        assert j.size and np.allclose(Db[j[0]], Qb[i])  # sample i of both at the same dense index
    m = len(Da) // 2
    fa = (Da[m] - Qa[k[m]]) / (Qa[k[m] + 1] - Qa[k[m]])
    fb = (Db[m] - Qb[k[m]]) / (Qb[k[m] + 1] - Qb[k[m]])
    assert np.allclose(fa, fa[0]) and np.allclose(fb, fa[0])


def test_seeded_pairs_planned_and_rechecked(world):
    """Two seeded start/goal pairs (both robots moving, TCPs in the shared workspace):
    planned prioritised, every path re-checked densely with the other robot where the plan
    had it, by FCL's distance on every pair (brute_force_valid)."""
    from casp_twin.engines.planning import densify
    from casp_twin.procedure.sync import plan_pair, random_pairs

    cell, w = world
    a, b = cell.robot_names[:2]
    pairs = random_pairs(cell, w, 2, seed=11)
    for i, pr in enumerate(pairs):
        s, g = pr["start"], pr["goal"]
        assert not np.allclose(s[a], g[a]) and not np.allclose(s[b], g[b])
        res = plan_pair(w, a, s[a], g[a], b, s[b], g[b], seed=i)
        first, second = res["order"]
        for mover, other, q_other in ((first, second, s[second]), (second, first, g[first])):
            path = res["paths"][mover].path
            assert np.allclose(path[0], s[mover]) and np.allclose(path[-1], g[mover])
            w.set_q(other, q_other)
            dense = densify(w._entry(mover).robot, path)
            for q in dense[:: max(1, len(dense) // 25)]:
                assert w.brute_force_valid(mover, q), f"pair {i}: {mover} collides at {np.degrees(q).round(1)}"


def test_bench_pairs_small(world):
    from casp_twin.procedure.sync import bench_pairs

    cell, _ = world
    r = bench_pairs(cell, n=2, seed=5)
    assert r["n"] == 2 and r["success_rate"] == 1.0 and not r["failures"] and len(r["times_s"]) == 2


def test_sync_check_finds_the_robots_meeting(world):
    """robot_2 swings from home into robot_1 and back while robot_1 stands there: both ends
    are free, the common-instant check names a robot_1 - robot_2 pair in between; the same
    motion of robot_2 beside robot_1 at home is free (the check sees the time, not just the
    end points). The meeting configuration is found by a seeded search."""
    from casp_twin.procedure.sync import sync_check

    cell, w = world
    a, b = cell.robot_names[:2]
    ha, hb = np.asarray(cell.robots[0].home_q), np.asarray(cell.robots[1].home_q)
    ra, rb = w._entry(a).robot, w._entry(b).robot
    rng = np.random.default_rng(2)
    found = None
    for _ in range(400):
        qa = rng.uniform(ra.lower, ra.upper)
        qb = rng.uniform(rb.lower, rb.upper)
        w.set_q(b, hb)
        if not w.is_valid(a, qa):
            continue
        w.set_q(a, qa)
        rep = w.check(b, qb)
        if rep.ok or not all(x.startswith(a + "/") or y.startswith(a + "/") for x, y in rep.pairs):
            continue  # not a meeting of the two robots only
        Qb = np.vstack([np.linspace(hb, qb, 30), np.linspace(qb, hb, 30)[1:]])
        w.set_q(a, ha)
        if w.valid_many(b, Qb).all():
            found = (qa, Qb)
            break
    assert found is not None
    qa, Qb = found
    hit = sync_check(w, a, np.tile(qa, (len(Qb), 1)), b, Qb)
    assert hit is not None
    assert any((x.startswith(a) and y.startswith(b)) or (x.startswith(b) and y.startswith(a)) for x, y in hit["pairs"])
    assert sync_check(w, a, np.tile(ha, (len(Qb), 1)), b, Qb) is None
