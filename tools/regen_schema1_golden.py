"""Regenerate tests/data/forcemap_schema1_golden.json with the schema-1 code of 9df385e on the
current bundled titan model (same query points and sample indices as the old golden file).

Run it from a checkout of 9df385e with the current urdf/kr1000_titan copied in:

    git worktree add --detach /tmp/g1 9df385e && cp urdf/kr1000_titan/* /tmp/g1/urdf/kr1000_titan/
    cd /tmp/g1 && CASP_TWIN_KERNELS=numpy PYTHONPATH=. python /path/to/regen_schema1_golden.py \
        OLD_GOLDEN.json NEW_GOLDEN.json
"""
import hashlib
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, "tests")
from casp_twin.forcemap.spec import load_map_spec
from casp_twin.forcemap.store import ForceMap, build_map, slice_from_map

old = json.loads(Path(sys.argv[1]).read_text())
d = Path("work")
d.mkdir(exist_ok=True)
(d / "small.yaml").write_text(old["spec"])
spec = load_map_spec(d / "small.yaml")
out = d / "small.sqlite"
if out.exists():
    out.unlink()
build_map(spec, out, workers=1, unit_size=500)
ABC = (-90, 0, 180)
def ih(a):
    return hashlib.sha256(np.ascontiguousarray(a, dtype=np.int64).tobytes()).hexdigest()
def L(a):
    return np.asarray(a).tolist()
def rng_entry(r, want):
    i = np.array(want["sample"]["index"])
    return {"n": len(r), "ids_codes_sha256": ih(np.column_stack([r.pose_id, r.code])), "limiting_sha256": ih(r.limiting),
            "singular_sha256": ih(r.singular), "gravity_ok_sha256": ih(r.gravity_ok), "ixy_sha256": ih(r.ixy),
            "cap_sum": L(r.cap.sum(axis=0)), "tau_sum": L(r.tau_g.sum(axis=0)), "q_sum": L(r.q.sum(axis=0)),
            "cond_sum": float(np.sum(r.cond)),
            "sample": {"index": L(i), "pose_id": L(r.pose_id[i]), "code": L(r.code[i]), "xyz": L(r.xyz[i]), "abc": L(r.abc[i]),
                       "q": L(r.q[i]), "cap": L(r.cap[i]), "limiting": L(r.limiting[i]), "cond": L(r.cond[i]), "tau_g": L(r.tau_g[i])}}
new = {"made_with": old["made_with"] + "; regenerated on the bundled titan with the jaw link", "spec": old["spec"]}
with ForceMap.open(out) as fm:
    c = fm.counts()
    new["counts"] = {k: c[k] for k in ("poses", "reachable_poses", "configurations")}
    new["range"] = {k: rng_entry(fm.range(-10, 10, json.loads(k)), v) for k, v in old["range"].items()}
    new["range_part"] = rng_entry(fm.range(1.0, 1.3, (0.2, 89.9, 0.0)), old["range_part"])
    new["nearest"] = []
    for n in old["nearest"]:
        px, pa, dist, r = fm.nearest(n["xyz"], n["abc"])
        new["nearest"].append({"xyz": n["xyz"], "abc": n["abc"], "pose_xyz": L(px), "pose_abc": L(pa), "distance": float(dist),
                               "pose_id": L(r.pose_id), "code": L(r.code), "cap": L(r.cap), "q": L(r.q), "m0": L(fm.m(r.q[0]))})
    new["slice"] = {}
    for comp in old["slice"]:
        sl = slice_from_map(fm, 1.2, ABC, comp)
        new["slice"][comp] = {"x": L(sl.x), "y": L(sl.y), "value": L(sl.value), "branch": L(sl.branch), "limiting": L(sl.limiting),
                              "q_nansum": float(np.nansum(sl.q))}
# sanity: what changed
for k in old["range"]:
    print(k, "cap_sum diff", np.abs(np.array(new["range"][k]["cap_sum"]) - old["range"][k]["cap_sum"]).max(),
          "hash same", new["range"][k]["ids_codes_sha256"] == old["range"][k]["ids_codes_sha256"])
print({k: (old["counts"][k], new["counts"][k]) for k in new["counts"]})
Path(sys.argv[2]).write_text(json.dumps(new))
