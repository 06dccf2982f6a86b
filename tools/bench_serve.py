"""A bounded load on casp serve over loopback: p50/p95 of the pages, of a validation and of a
placement check, and the error count (must be 0).

    .venv/bin/python tools/bench_serve.py                 # 20 clients for 30 s, 3 placement checks
    .venv/bin/python tools/bench_serve.py --clients 5 --seconds 10 --checks 1

It starts ``casp serve`` on a free loopback port with a fresh workspace, runs the placement
checks first (one after another: the app runs one job at a time by default, so a check's time
is the job's), then the clients, each requesting the run list, the form of an example, a check's
result page, the API's job list and a validation in turn. Prints versions and the CPU.
"""

from __future__ import annotations

import argparse
import http.client
import json
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASE = ROOT / "scenes" / "motions" / "tensile_25kN.yaml"


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _req(conn: http.client.HTTPConnection, method: str, path: str, body: bytes | None = None) -> tuple[int, bytes]:
    conn.request(method, path, body=body, headers={"Content-Type": "application/json"} if body else {})
    r = conn.getresponse()
    return r.status, r.read()


def _pct(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    return xs[min(len(xs) - 1, int(round(q * (len(xs) - 1))))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--clients", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--checks", type=int, default=3, help="placement checks, one after another")
    a = ap.parse_args(argv)
    if not (1 <= a.clients <= 100 and 1 <= a.seconds <= 300 and 0 <= a.checks <= 20):
        ap.error("bounds: --clients 1..100, --seconds 1..300, --checks 0..20")
    port = _port()
    ws = tempfile.mkdtemp(prefix="casp-bench-serve-")
    srv = subprocess.Popen([sys.executable, "-m", "casp_twin.cli", "serve", "--port", str(port), "--workspace", ws],
                           stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=dict(os.environ, MPLBACKEND="Agg"))
    try:
        t_end = time.time() + 60
        while True:
            try:
                c = http.client.HTTPConnection("127.0.0.1", port, timeout=5)
                _req(c, "GET", "/api/examples")
                break
            except OSError:
                if time.time() > t_end or srv.poll() is not None:
                    print("the server did not start", file=sys.stderr)
                    return 1
                time.sleep(0.2)
        body = json.dumps({"yaml": CASE.read_text(encoding="utf-8")}).encode()
        checks, check_page, errors = [], None, []
        for _ in range(a.checks):
            t0 = time.perf_counter()
            st, raw = _req(c, "POST", "/api/place", body)
            if st != 202:
                errors.append(f"place {st}")
                continue
            jid = json.loads(raw)["id"]
            while True:
                st, raw = _req(c, "GET", f"/api/jobs/{jid}")
                j = json.loads(raw)
                if j["state"] not in ("queued", "running"):
                    break
                time.sleep(0.1)
            checks.append(time.perf_counter() - t0)
            if j["state"] != "done" or not j["feasible"]:
                errors.append(f"place {j['state']} feasible={j['feasible']}")
            check_page = f"/jobs/{jid}"
        pages = ["/", "/new?example=tensile_25kN", "/api/jobs"] + ([check_page] if check_page else [])
        lat: dict[str, list[float]] = {p: [] for p in pages + ["POST /api/validate"]}
        lock = threading.Lock()
        stop = time.time() + a.seconds

        def client(k: int) -> None:
            conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
            i = k
            while time.time() < stop:
                seq = pages + ["POST /api/validate"]
                p = seq[i % len(seq)]
                i += 1
                t0 = time.perf_counter()
                try:
                    st, _ = _req(conn, "POST", "/api/validate", body) if p.startswith("POST") else _req(conn, "GET", p)
                except OSError as e:
                    with lock:
                        errors.append(f"{p}: {e}")
                    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=30)
                    continue
                dt = time.perf_counter() - t0
                with lock:
                    lat[p].append(dt)
                    if st != 200:
                        errors.append(f"{p}: HTTP {st}")

        th = [threading.Thread(target=client, args=(k,)) for k in range(a.clients)]
        cpu0 = os.times()
        for t in th:
            t.start()
        for t in th:
            t.join()
        n = sum(len(v) for v in lat.values())
        print(f"casp serve on loopback: {a.clients} clients for {a.seconds:g} s, {n} requests ({n / a.seconds:.0f}/s), "
              f"{len(errors)} errors")
        print(f"{'request':34s} {'n':>6s} {'p50 [ms]':>9s} {'p95 [ms]':>9s}")
        for p, v in lat.items():
            print(f"{p:34s} {len(v):6d} {1e3 * statistics.median(v) if v else float('nan'):9.1f} {1e3 * _pct(v, 0.95):9.1f}")
        if checks:
            print(f"{'placement check (submit..done)':34s} {len(checks):6d} {1e3 * statistics.median(checks):9.0f} {1e3 * _pct(checks, 0.95):9.0f}")
        import fastapi
        import uvicorn

        print(f"python {platform.python_version()}, fastapi {fastapi.__version__}, uvicorn {uvicorn.__version__}, "
              f"{platform.processor() or platform.machine()}, {os.cpu_count()} CPUs; client CPU {os.times().user - cpu0.user:.1f} s")
        for e in errors[:10]:
            print("error:", e)
        return 1 if errors else 0
    finally:
        srv.terminate()
        try:
            srv.wait(20)
        except subprocess.TimeoutExpired:
            srv.kill()


if __name__ == "__main__":
    sys.exit(main())
