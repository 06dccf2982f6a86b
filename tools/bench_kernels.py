"""Benchmark: batched numpy kernels vs a per-configuration PyBullet loop, same samples, one run.

Both sides compute the same numbers for the same seeded configurations: the TCP Jacobian,
the gravity torques, the condition number and from them the 12 per-axis capacities (the
PyBullet side takes J and g(q) from PyBullet and runs the same formulas per configuration). Reports throughput of
each kernel, the ratio and the largest difference. IK is timed on its own (PyBullet has no
analytic IK) with its FK round-trip error.

    python tools/bench_kernels.py [--robot kr1000_titan] [--n 100000] [--pybullet-n N] [--json]

``--pybullet-n`` times the PyBullet loop on the first N samples only (default: all n) and
compares those N; the per-second rates are comparable either way.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from casp_twin import kinematics as K  # noqa: E402
from casp_twin import statics as S  # noqa: E402
from casp_twin.robot import load_robot  # noqa: E402

_WORKER_ROBOT = {}


def _init_worker(robot_name):
    """Load the robot once per worker process, outside the timed calls."""
    _WORKER_ROBOT["r"] = load_robot(robot_name)


def _capacity_chunk(q):
    return _WORKER_ROBOT["r"].capacity(q, check=False).cap


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="kr1000_titan")
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--pybullet-n", type=int, default=None)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    robot = load_robot(a.robot)
    rng = np.random.default_rng(a.seed)
    q = rng.uniform(robot.lower, robot.upper, size=(a.n, 6))
    g_vec = np.asarray(robot.gravity)
    robot.capacity(q[:100], check=False)  # warm-up

    def best_of(f, k=3):
        ts = []
        out = None
        for _ in range(k):
            t0 = time.perf_counter()
            out = f()
            ts.append(time.perf_counter() - t0)
        return min(ts), out

    # ---- batched kernels (one process)
    t_jac, J = best_of(lambda: K.jacobian(robot.kin, q))
    t_grav, G = best_of(lambda: K.gravity_torque(robot.kin, q, g_vec))
    t_cap, res = best_of(lambda: robot.capacity(q, check=False))
    T = K.fk(robot.kin, q)
    t_ik, (qs, ok) = best_of(lambda: robot.ik_batch(T), k=2)
    # IK accuracy: every valid branch maps back to its pose
    sel = ok
    Tb = K.fk(robot.kin, qs[sel])
    Tref = np.repeat(T[:, None], 8, axis=1)[sel]
    ik_err = float(np.abs(Tb - Tref).max()) if sel.any() else float("nan")

    # ---- batched, all cores
    chunks = np.array_split(q, a.workers * 4)
    with ProcessPoolExecutor(a.workers, initializer=_init_worker, initargs=(a.robot,)) as ex:
        list(ex.map(_capacity_chunk, [c[:10] for c in chunks[: a.workers]]))  # start the workers
        t0 = time.perf_counter()
        caps = list(ex.map(_capacity_chunk, chunks))
        t_cap_mp = time.perf_counter() - t0
    cap_mp = np.concatenate(caps)

    # ---- PyBullet loop
    from casp_twin.twin import Twin

    npb = a.pybullet_n or a.n
    twin = Twin()
    twin.add_robot(robot, name="r")
    qpb = q[:npb]
    J_pb = np.empty((npb, 6, 6))
    G_pb = np.empty((npb, 6))
    cap_pb = np.empty((npb, 12))
    t0 = time.perf_counter()
    for i in range(npb):
        Ji = twin.jacobian("r", qpb[i])
        gi = twin.gravity_torque("r", qpb[i])
        if robot.counterbalance is not None:
            gi = gi + robot.counterbalance.torque_offset(qpb[i : i + 1])[0]
        J_pb[i] = Ji
        G_pb[i] = gi
        # the same numbers as the batched capacity: condition number, singular -> 0, 12 axes
        cond = K.condition_number(Ji[None], robot.char_length)[0]
        c, _, _ = S.axis_capacity(Ji[None], gi[None], robot.tau_min, robot.tau_max)
        cap_pb[i] = c[0] if cond <= robot.cond_max else 0.0
    t_pb = time.perf_counter() - t0
    twin.close()

    cap_diff = float(np.abs(res.cap[:npb] - cap_pb).max())
    jac_diff = float(np.abs(J[:npb] - J_pb).max())
    grav_diff = float(np.abs(G[:npb] - G_pb + (robot.counterbalance.torque_offset(qpb) if robot.counterbalance else 0)).max())
    mp_diff = float(np.abs(cap_mp - res.cap).max())

    batch_per_s = a.n / t_cap
    pb_per_s = npb / t_pb
    out = {
        "robot": robot.name,
        "n": a.n,
        "pybullet_n": npb,
        "batch_per_s": batch_per_s,
        "pybullet_per_s": pb_per_s,
        "ratio": batch_per_s / pb_per_s,
        "max_abs_diff": cap_diff,
        "capacity_evals_per_s": batch_per_s * 12,
        "capacity_evals_per_s_all_cores": a.n * 12 / t_cap_mp,
        "workers": a.workers,
        "all_cores_max_abs_diff": mp_diff,
        "jacobian_per_s": a.n / t_jac,
        "jacobian_max_abs_diff": jac_diff,
        "gravity_per_s": a.n / t_grav,
        "gravity_max_abs_diff_nm": grav_diff,
        "ik_poses_per_s": a.n / t_ik,
        "ik_branches_found_per_pose": float(ok.sum() / a.n),
        "ik_fk_roundtrip_max_err": ik_err,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "cpu": platform.processor() or platform.machine(),
        "cores": os.cpu_count(),
    }
    if a.json:
        print(json.dumps(out))
        return 0
    print(f"robot {robot.name}, {a.n} seeded configurations (PyBullet loop on {npb}), numpy {np.__version__}, {os.cpu_count()} cores")
    print(f"{'kernel':34}{'batched /s':>14}{'max |diff| vs PyBullet':>26}")
    print(f"{'Jacobian (6x6 at TCP)':34}{a.n / t_jac:14.0f}{jac_diff:26.3g}")
    print(f"{'gravity torques [N*m]':34}{a.n / t_grav:14.0f}{grav_diff:26.3g}")
    print(f"{'capacity (FK+J+g+cond+12 axes)':34}{batch_per_s:14.0f}{cap_diff:26.3g} N")
    print(f"{'  = capacity evaluations':34}{batch_per_s * 12:14.0f}  (x12 directions, 1 process)")
    print(f"{'  all cores':34}{a.n * 12 / t_cap_mp:14.0f}  ({a.workers} processes)")
    print(f"{'IK, 8 branches per pose':34}{a.n / t_ik:14.0f}  FK(IK) error {ik_err:.2g}")
    print(f"PyBullet loop (J + g + capacity per configuration): {pb_per_s:.0f} /s")
    print(f"ratio batched / PyBullet loop: {batch_per_s / pb_per_s:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
