"""Submit a motion to casp serve, check its placement, run its dry run, print the verdict.

usage: python docs/api_example.py MOTION.yaml [URL] (token in CASP_SERVE_TOKEN); exit 0 on GO
"""
import json
import os
import sys
import time
import urllib.error
import urllib.request

URL = sys.argv[2] if len(sys.argv) > 2 else "http://127.0.0.1:8765"
TOKEN = os.environ.get("CASP_SERVE_TOKEN")


def call(method, path, body=None):
    req = urllib.request.Request(URL + path, method=method, data=None if body is None else json.dumps(body).encode(),
                                 headers={"Content-Type": "application/json",
                                          **({"Authorization": f"Bearer {TOKEN}"} if TOKEN else {})})
    try:
        with urllib.request.urlopen(req, timeout=30) as r:
            return json.loads(r.read())
    except urllib.error.HTTPError as e:  # 4xx: one line naming the field and the rule
        sys.exit(f"{method} {path}: {e.code} {json.loads(e.read())['error']}")


def wait(job):
    while job["state"] in ("queued", "running"):
        time.sleep(2)
        job = call("GET", f"/api/jobs/{job['id']}")
    if job["state"] != "done":
        sys.exit(f"job {job['id']} {job['state']}: {job.get('error')}")
    return job


motion = {"yaml": open(sys.argv[1], encoding="utf-8").read()}
print("valid:", call("POST", "/api/validate", motion)["name"])
check = wait(call("POST", "/api/place", motion))
place = call("GET", f"/api/jobs/{check['id']}/placement")
print(f"placement: feasible {place['feasible']}, margin {place['min_margin']}, robot {place.get('robot')}")
if not place["feasible"]:
    for s in place.get("suggestions", []):
        print("  suggestion:", s["change"])
    sys.exit(1)
run = wait(call("POST", "/api/jobs", {**motion, "kind": "dryrun"}))
print(f"dry run: {run['verdict']} ({URL}/jobs/{run['id']}; files: {URL}/api/jobs/{run['id']}/zip)")
sys.exit(0 if run["verdict"] == "GO" else 1)
