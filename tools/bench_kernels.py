"""Benchmark: the capacity kernel (FK + J + g + condition number + 12 per-axis capacities)
and the IK, compiled vs numpy vs per-configuration loops over Pinocchio and PyBullet, side by
side in one run on the same seeded configurations.

Methods, each timed in every one of ``--rounds`` interleaved rounds (best round counts):

* ``compiled``: ``Robot.capacity`` on the compiled kernels (casp_twin.kernels._jit_kernels), on one
  thread and on all usable cores (the thread pool);
* ``numpy``: the same call with the numpy reference (``CASP_TWIN_KERNELS=numpy``), one core;
* ``pinocchio loop`` (``pinocchio_loop_per_s``): a Python loop, per configuration
  Pinocchio's ``computeFrameJacobian`` (TCP, LOCAL_WORLD_ALIGNED) and
  ``computeGeneralizedGravity``, then the condition number, singular masking and 12-axis
  capacity of the whole batch by the project's batched numpy formulas: the same work, done
  the fastest way a Python user of Pinocchio has;
* ``pinocchio per-configuration loop``: the same, with the numpy formulas called per
  configuration inside the loop (as the PyBullet loop);
* ``pinocchio J+g loop``: the loop with only the two Pinocchio calls (no condition number,
  no capacity), the floor of any Python loop over Pinocchio, less work than the others;
* ``PyBullet loop``: as the Pinocchio loop with PyBullet's Jacobian and inverse dynamics.

Pinocchio's own C++ loop is not reachable from Python (it has no batched call for these
quantities); it is not measured here. Pinocchio is the benchmark-only extra
``pip install -e ".[bench]"`` (package ``pin``); without it those lines are skipped.

IK: ``Robot.ik_batch`` (all 8 branches, turns and limits) compiled vs numpy, with the
FK(IK) error of the compiled result. Short commands: the CPU time of ``casp ik`` and
``casp capacity`` as whole processes (they stay on numpy: batches under
``casp_twin.kernels._jit.MIN_BATCH`` rows).

The machine's load average is printed before and after: on a busy machine the absolute
rates drop, the ratios much less.

    python tools/bench_kernels.py [--robot kr1000_titan] [--n 200000] [--loop-n 3000] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

import benchenv  # noqa: E402

from casp_twin.kernels import _jit  # noqa: E402
from casp_twin.kernels import kinematics as K  # noqa: E402
from casp_twin.kernels import statics as S  # noqa: E402
from casp_twin.models.robot import load_robot  # noqa: E402


def usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def same_work(robot, J, g):
    """Condition number, singular masking and the 12 capacities of ONE configuration with
    the project's numpy formulas (what every per-configuration loop below does after J, g)."""
    cond = K.condition_number(J[None], robot.char_length)[0]
    c, lim, _ = S.axis_capacity(J[None], g[None], robot.tau_min, robot.tau_max)
    return (c[0], lim[0]) if cond <= robot.cond_max else (np.zeros(12), np.full(12, -1))


def pinocchio_model(robot):
    """Pinocchio model of the same URDF with a TCP frame on joint 6, or None."""
    try:
        import pinocchio as pin
    except ImportError:
        return None
    model = pin.buildModelFromUrdf(str(robot.model.path))
    jid = model.getJointId(robot.joint_names[5])
    T = robot.T_last_tcp
    fid = model.addFrame(pin.Frame("casp_tcp", jid, 0, pin.SE3(T[:3, :3].copy(), T[:3, 3].copy()), pin.FrameType.OP_FRAME))
    # the map from our joint order to Pinocchio's configuration vector
    idx = [model.joints[model.getJointId(n)].idx_q for n in robot.joint_names]
    return pin, model, model.createData(), fid, np.array(idx)


def command_cpu(args) -> float:
    """CPU time [s] of one ``casp`` process (user + system)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run([sys.executable, "-m", "casp_twin.cli", *args], check=True, capture_output=True, cwd=ROOT)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="kr1000_titan")
    ap.add_argument("--n", type=int, default=200_000, help="configurations for the batched kernels")
    ap.add_argument("--loop-n", type=int, default=3000, help="configurations for the per-configuration loops")
    ap.add_argument("--ik-n", type=int, default=50_000, help="poses for the IK comparison")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-commands", action="store_true", help="skip timing the casp ik / capacity processes")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    load_before = os.getloadavg()
    load1_before = benchenv.load_average()
    if not _jit.available():
        print("numba is not installed: nothing compiled to compare", file=sys.stderr)
        return 1
    from casp_twin.kernels import _jit_kernels as JK

    robot = load_robot(a.robot)
    rng = np.random.default_rng(a.seed)
    q = rng.uniform(robot.lower, robot.upper, size=(a.n, 6))
    nl = min(a.loop_n, a.n)
    ql = q[:nl]
    T_ik = K.fk(robot.kin, q[: a.ik_n])

    t0 = time.perf_counter()
    with _jit.backend("numba"):
        robot.capacity(q[:10], check=False)
        robot.ik_batch(T_ik[:10])
    first_call_s = time.perf_counter() - t0  # load (or compile) of the kernels used here

    pin_m = pinocchio_model(robot)
    from casp_twin.engines.twin import Twin

    twin = Twin()
    twin.add_robot(robot, name="r")
    cb = robot.counterbalance

    def cap_numpy():
        with _jit.backend("numpy"):
            return robot.capacity(q, check=False)

    def cap_compiled_1():
        args = (robot.kin, q, robot.gravity, cb, robot.tau_min, robot.tau_max, robot.char_length, robot.cond_max)
        return JK.capacity(*args, par=False)

    def cap_compiled_all():
        with _jit.backend("numba"):
            return robot.capacity(q, check=False)

    def loop_pinocchio(mode="batched"):
        """mode: 'batched' (J, g per configuration, then the batched numpy formulas),
        'per_config' (the formulas per configuration too), 'jg' (J, g only)."""
        pin, model, data, fid, idx = pin_m
        cap = np.empty((nl, 12))
        J_all = np.empty((nl, 6, 6))
        G_all = np.empty((nl, 6))
        qv = np.zeros(model.nq)
        for i in range(nl):
            qv[idx] = ql[i]
            Ji = pin.computeFrameJacobian(model, data, qv, fid, pin.LOCAL_WORLD_ALIGNED)[:, idx]
            gi = pin.computeGeneralizedGravity(model, data, qv)[idx]
            if mode == "per_config":
                if cb is not None:
                    gi = gi + cb.torque_offset(ql[i : i + 1])[0]
                cap[i] = same_work(robot, Ji, gi)[0]
            J_all[i], G_all[i] = Ji, gi
        if mode == "batched":
            if cb is not None:
                G_all += cb.torque_offset(ql)
            with _jit.backend("numpy"):
                cond = K.condition_number(J_all, robot.char_length)
                c, _, _ = S.axis_capacity(J_all, G_all, robot.tau_min, robot.tau_max)
            cap = np.where((cond <= robot.cond_max)[:, None], c, 0.0)
        return cap, J_all, G_all

    def loop_pybullet():
        cap = np.empty((nl, 12))
        for i in range(nl):
            Ji = twin.jacobian("r", ql[i])
            gi = twin.gravity_torque("r", ql[i])
            if cb is not None:
                gi = gi + cb.torque_offset(ql[i : i + 1])[0]
            cap[i] = same_work(robot, Ji, gi)[0]
        return cap

    def ik_numpy():
        with _jit.backend("numpy"):
            return robot.ik_batch(T_ik)

    def ik_compiled():
        with _jit.backend("numba"):
            return robot.ik_batch(T_ik)

    methods = {
        "numpy": cap_numpy,
        "compiled_1": cap_compiled_1,
        "compiled_all": cap_compiled_all,
        "pybullet_loop": loop_pybullet,
        "ik_numpy": ik_numpy,
        "ik_compiled": ik_compiled,
    }
    if pin_m is not None:
        methods["pinocchio_loop"] = loop_pinocchio
        methods["pinocchio_per_config_loop"] = lambda: loop_pinocchio("per_config")
        methods["pinocchio_jg_loop"] = lambda: loop_pinocchio("jg")
    best = dict.fromkeys(methods, np.inf)
    best_cpu = dict.fromkeys(methods, np.inf)
    out = {}
    for _ in range(a.rounds):
        for name, f in methods.items():
            c0 = time.process_time()
            t0 = time.perf_counter()
            out[name] = f()
            best[name] = min(best[name], time.perf_counter() - t0)
            best_cpu[name] = min(best_cpu[name], time.process_time() - c0)
    twin.close()

    ref = out["numpy"]
    new = out["compiled_all"]
    new1 = out["compiled_1"]
    cap_pb = out["pybullet_loop"]

    def rel(a_, b_):
        with np.errstate(divide="ignore", invalid="ignore"):
            return float(np.max(np.where(b_ != 0, np.abs(a_ - b_) / np.abs(b_), np.abs(a_ - b_)), initial=0.0))

    rate = {k: (nl if k.endswith("loop") else (a.ik_n if k.startswith("ik") else a.n)) / t for k, t in best.items()}
    qs, ok = out["ik_compiled"]
    Tb = K.fk(robot.kin, qs[ok])
    ik_err = float(np.abs(Tb - np.repeat(T_ik[:, None], 8, axis=1)[ok]).max()) if ok.any() else float("nan")
    qs0, ok0 = out["ik_numpy"]
    res = {
        "robot": robot.name,
        "n": a.n,
        "loop_n": nl,
        "ik_n": a.ik_n,
        "rounds": a.rounds,
        "capacity_configs_per_s_all_cores": rate["compiled_all"],
        "capacity_evals_per_s_all_cores": 12 * rate["compiled_all"],
        "capacity_configs_per_s_1_core": rate["compiled_1"],
        "threads": JK.threads(),
        # per CPU second of this process (all its threads): less sensitive to a busy machine
        "capacity_configs_per_cpu_s_1_core": a.n / best_cpu["compiled_1"],
        "capacity_configs_per_cpu_s_all_cores": a.n / best_cpu["compiled_all"],
        "numpy_configs_per_cpu_s": a.n / best_cpu["numpy"],
        # the same per CPU second for every method (one-thread compiled kernel / method):
        # on a loaded machine the fairest per-core comparison
        "cpu_ratios_1_core": {
            k: (a.n / best_cpu["compiled_1"]) / ((nl if k.endswith("loop") else a.n) / best_cpu[k])
            for k in best_cpu
            if not k.startswith("ik") and k not in ("compiled_1", "compiled_all")
        },
        "ik_cpu_speedup": best_cpu["ik_numpy"] / best_cpu["ik_compiled"],
        "numpy_configs_per_s": rate["numpy"],
        "ratio_vs_numpy_1_core": rate["compiled_1"] / rate["numpy"],
        "ratio_vs_numpy_all_cores": rate["compiled_all"] / rate["numpy"],
        "pybullet_loop_per_s": rate["pybullet_loop"],
        "ratio_vs_pybullet_loop": rate["compiled_all"] / rate["pybullet_loop"],
        "ratio_vs_pybullet_loop_1_core": rate["compiled_1"] / rate["pybullet_loop"],
        "pinocchio_loop_per_s": rate.get("pinocchio_loop"),
        "ratio_vs_pinocchio_loop": rate["compiled_all"] / rate["pinocchio_loop"] if pin_m else None,
        "ratio_vs_pinocchio_loop_1_core": rate["compiled_1"] / rate["pinocchio_loop"] if pin_m else None,
        "pinocchio_per_config_loop_per_s": rate.get("pinocchio_per_config_loop"),
        "ratio_vs_pinocchio_per_config_loop": rate["compiled_all"] / rate["pinocchio_per_config_loop"] if pin_m else None,
        "pinocchio_jg_loop_per_s": rate.get("pinocchio_jg_loop"),
        "ratio_vs_pinocchio_jg_loop": rate["compiled_all"] / rate["pinocchio_jg_loop"] if pin_m else None,
        "pinocchio_cpp_loop_per_s": None,  # not reachable from Python: not measured
        # accuracy: compiled vs the numpy reference (all n) and vs the loops (first loop_n)
        "max_abs_diff": float(np.abs(new.cap - ref.cap).max()),
        "max_rel_diff_vs_numpy": rel(new.cap, ref.cap),
        "limiting_mismatches_vs_numpy": int(np.sum(new.limiting != ref.limiting)),
        "singular_mismatches_vs_numpy": int(np.sum(new.singular != ref.singular)),
        "one_vs_all_cores_identical": bool(np.array_equal(new1[1], new.cap)),
        "max_abs_diff_vs_pybullet_n": float(np.abs(new.cap[:nl] - cap_pb).max()),
        "max_abs_diff_vs_pinocchio_n": float(np.abs(new.cap[:nl] - out["pinocchio_loop"][0]).max()) if pin_m else None,
        "max_abs_diff_vs_pinocchio_per_config_n": float(np.abs(new.cap[:nl] - out["pinocchio_per_config_loop"][0]).max()) if pin_m else None,
        "ik_poses_per_s_numpy": rate["ik_numpy"],
        "ik_poses_per_s_compiled": rate["ik_compiled"],
        "ik_speedup": rate["ik_compiled"] / rate["ik_numpy"],
        "ik_branch_mismatches_vs_numpy": int(np.sum(ok != ok0)),
        "ik_branches_found_per_pose": float(ok.sum() / a.ik_n),
        "ik_fk_roundtrip_max_err": ik_err,
        "first_call_s": first_call_s,
        "min_batch_compiled": _jit.MIN_BATCH,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "numba": __import__("numba").__version__,
        "pinocchio": pin_m[0].__version__ if pin_m else None,
        "cpu": benchenv.cpu_model(),
        "cores": usable_cores(),
        "load_avg_before": [round(x, 2) for x in load_before],
        "load_avg_after": [round(x, 2) for x in os.getloadavg()],
        "machine": benchenv.machine(load1_before),
    }
    if not a.no_commands:
        from casp_twin.models.poses import matrix_to_abc

        # a reachable pose: FK of a configuration inside the limits
        q_cmd = np.clip(np.radians([10.0, -80.0, 100.0, 20.0, 40.0, 30.0]), robot.lower, robot.upper)
        T_cmd = robot.fk(q_cmd)[0]
        pose = ",".join(f"{v:.6f}" for v in (*T_cmd[:3, 3], *matrix_to_abc(T_cmd[:3, :3])))
        res["casp_ik_cpu_s"] = command_cpu(["ik", "--robot", a.robot, "--pose", pose])
        res["casp_capacity_cpu_s"] = command_cpu(["capacity", "--robot", a.robot, "--pose", pose])
    if a.json:
        print(json.dumps(res))
        return 0
    print(f"robot {robot.name}: {a.n} seeded configurations (loops on the first {nl}), {a.rounds} interleaved rounds, best of each")
    print(benchenv.machine_line(res["machine"]) + f", numba {res['numba']}, {res['cores']} usable cores")
    print(f"{'capacity (FK+J+g+cond+12 axes)':42}{'configs/s':>12}{'ratio':>10}")
    print(f"{'compiled, all cores (' + str(res['threads']) + ' threads)':42}{rate['compiled_all']:12.0f}{1.0:10.1f}")
    print(f"{'compiled, 1 core':42}{rate['compiled_1']:12.0f}{rate['compiled_1'] / rate['compiled_all']:10.2f}")
    print(f"{'numpy reference, 1 core':42}{rate['numpy']:12.0f}{rate['numpy'] / rate['compiled_all']:10.3f}")
    if pin_m:
        print(f"{'Pinocchio loop + batched numpy formulas':42}{rate['pinocchio_loop']:12.0f}{rate['pinocchio_loop'] / rate['compiled_all']:10.4f}")
        print(f"{'Pinocchio loop, formulas per config':42}{rate['pinocchio_per_config_loop']:12.0f}{rate['pinocchio_per_config_loop'] / rate['compiled_all']:10.4f}")
        print(f"{'Python loop over Pinocchio, J + g only':42}{rate['pinocchio_jg_loop']:12.0f}{rate['pinocchio_jg_loop'] / rate['compiled_all']:10.4f}")
    else:
        print("Pinocchio not installed (pip install -e '.[bench]'): its loops skipped")
    print(f"{'Python loop over PyBullet, same work':42}{rate['pybullet_loop']:12.0f}{rate['pybullet_loop'] / rate['compiled_all']:10.4f}")
    print(f"= {12 * rate['compiled_all']:.3g} capacity evaluations/s on all cores; "
          f"compiled / numpy {res['ratio_vs_numpy_all_cores']:.1f}x (1 core {res['ratio_vs_numpy_1_core']:.1f}x)"
          + (f", / Pinocchio loop {res['ratio_vs_pinocchio_loop']:.1f}x (per config {res['ratio_vs_pinocchio_per_config_loop']:.0f}x, J+g only {res['ratio_vs_pinocchio_jg_loop']:.1f}x)" if pin_m else "")
          + f", / PyBullet loop {res['ratio_vs_pybullet_loop']:.0f}x")
    print(f"accuracy: max |compiled - numpy| {res['max_abs_diff']:.3g} N (relative {res['max_rel_diff_vs_numpy']:.2g}), "
          f"{res['limiting_mismatches_vs_numpy']} limiting-joint and {res['singular_mismatches_vs_numpy']} singular-flag mismatches; "
          f"vs PyBullet {res['max_abs_diff_vs_pybullet_n']:.3g} N"
          + (f", vs Pinocchio {res['max_abs_diff_vs_pinocchio_n']:.3g} N" if pin_m else ""))
    print(f"IK (8 branches, turns, limits), {a.ik_n} poses: compiled {rate['ik_compiled']:.0f}/s, numpy {rate['ik_numpy']:.0f}/s, "
          f"{res['ik_speedup']:.1f}x; FK(IK) error {ik_err:.2g}; {res['ik_branch_mismatches_vs_numpy']} branch mismatches")
    print(f"per CPU second (this process, all threads): compiled {res['capacity_configs_per_cpu_s_1_core']:.0f} configs/s on 1 thread, "
          f"{res['capacity_configs_per_cpu_s_all_cores']:.0f} on {res['threads']}; numpy {res['numpy_configs_per_cpu_s']:.0f}")
    print("per CPU second, one compiled thread vs: " + ", ".join(f"{k} {v:.1f}x" for k, v in res["cpu_ratios_1_core"].items())
          + f"; IK {res['ik_cpu_speedup']:.1f}x")
    print(f"first compiled call in this process (cache load or compile): {first_call_s:.2f} s")
    if not a.no_commands:
        print(f"casp ik: {res['casp_ik_cpu_s']:.2f} s CPU, casp capacity: {res['casp_capacity_cpu_s']:.2f} s CPU (whole processes)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
