"""The FastAPI app of ``casp serve``: JSON endpoints under ``/api`` and the pages that use them.

A face like the CLI: it parses, calls the library (through :mod:`.actions` and the job
runner), renders. Every page action is a JSON endpoint too (``/docs`` lists them).
"""

from __future__ import annotations

import asyncio
import hmac
import io
import json
import math
import time
import zipfile
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request
from fastapi.responses import (
    FileResponse,
    HTMLResponse,
    JSONResponse,
    PlainTextResponse,
    RedirectResponse,
    Response,
    StreamingResponse,
)
from fastapi.staticfiles import StaticFiles
from fastapi.templating import Jinja2Templates

from ..errors import InputError
from . import actions, forms, render
from .jobs import BusyError, JobRunner, is_terminal
from .workspace import Workspace

HERE = Path(__file__).resolve().parent
MAX_BODY_BYTES = actions.MAX_MOTION_BYTES + 64_000  # a motion and its form fields
TOKEN_COOKIE = "casp_token"


def _err(status: int, message: str, **extra) -> JSONResponse:
    return JSONResponse({"ok": False, "error": " ".join(str(message).split())[:600], **extra}, status_code=status)


def create_app(workspace, cell=None, token: str | None = None, max_running: int = 1, max_queued: int = 8,
               allow_test_kinds: bool = False, start_runner: bool = True) -> FastAPI:
    ws = Workspace(workspace)
    cell_path = Path(cell).resolve() if cell else actions.DEFAULT_CELL
    cell_obj = actions.load_cell(cell_path)
    plan = actions.cell_plan(cell_obj)
    runner = JobRunner(ws, cell_path, max_running=max_running, max_queued=max_queued, allow_test_kinds=allow_test_kinds)

    from contextlib import asynccontextmanager

    @asynccontextmanager
    async def lifespan(app):
        if start_runner:
            runner.start()
        try:
            yield
        finally:
            runner.stop()

    app = FastAPI(title="casp-twin", version="0.1.0", lifespan=lifespan,
                  description="Enter a testing motion, check its placement, run its dry run, read the results. "
                              "Every page action is one of these endpoints (docs/api.md).")
    app.state.ws, app.state.runner, app.state.cell = ws, runner, cell_path
    templates = Jinja2Templates(directory=str(HERE / "templates"))
    templates.env.autoescape = True
    templates.env.filters["blank"] = lambda v: "" if v is None else v
    templates.env.filters["when"] = lambda t: time.strftime("%Y-%m-%d %H:%M", time.localtime(t)) if t else ""
    templates.env.filters["num"] = lambda v, nd=3: (f"{v:.{nd}f}" if isinstance(v, (int, float)) and math.isfinite(v) else "")
    templates.env.globals.update(forms=forms, examples=lambda: list(actions.examples()))
    app.mount("/static", StaticFiles(directory=str(HERE / "static")), name="static")

    # ------------------------------------------------------------------ guards
    loopback_hosts = {"127.0.0.1", "localhost", "::1", "[::1]"}

    @app.middleware("http")
    async def guard(request: Request, call_next):
        host = request.headers.get("host", "")
        name = host.rsplit(":", 1)[0] if not host.endswith("]") else host
        if token is None and name not in loopback_hosts:  # a DNS-rebinding page cannot reach the lab PC's app
            return _err(421, f"this app answers on loopback only (Host {host[:80]!r}); start it with --token to serve other hosts")
        if request.method not in ("GET", "HEAD", "OPTIONS"):
            site = request.headers.get("sec-fetch-site")  # a browser's own word: same-origin, same-site, cross-site, none
            origin = request.headers.get("origin")
            foreign = site in ("cross-site", "same-site") if site else (origin is not None and origin.split("://", 1)[-1] != host)
            if foreign:
                return _err(403, "a request from another site is refused (the app's own pages and scripts only)")
        if token is not None:
            given = request.headers.get("authorization", "")
            given = given[7:] if given.lower().startswith("bearer ") else request.cookies.get(TOKEN_COOKIE, "")
            q = request.query_params.get("token")
            ok = hmac.compare_digest(given.encode(), token.encode()) or (q is not None and hmac.compare_digest(q.encode(), token.encode()))
            if not ok:
                return _err(401, "a token is required: send 'Authorization: Bearer TOKEN' or open the URL casp serve printed")
            if q is not None:  # the token of the printed URL becomes a cookie; the URL loses it
                r = RedirectResponse(request.url.remove_query_params("token").path, status_code=303)
                r.set_cookie(TOKEN_COOKIE, token, httponly=True, samesite="strict")
                return r
        if request.method in ("POST", "PUT", "PATCH"):
            n = request.headers.get("content-length")
            if n is None and request.headers.get("transfer-encoding"):
                return _err(411, "a request body needs a Content-Length")
            if n is not None and (not n.isdigit() or int(n) > MAX_BODY_BYTES):
                return _err(413, f"the request body must be at most {MAX_BODY_BYTES // 1000} kB (a motion: at most "
                                 f"{actions.MAX_MOTION_BYTES // 1_000_000} MB)")
        resp = await call_next(request)
        resp.headers.setdefault("X-Content-Type-Options", "nosniff")
        resp.headers.setdefault("Referrer-Policy", "same-origin")
        return resp

    # ------------------------------------------------------------------ helpers
    def motion_of(body: Any) -> tuple[dict, Any]:
        """The motion of a request (``{"motion": {...}}`` or ``{"yaml": "..."}``), parsed as the CLI parses."""
        if not isinstance(body, dict):
            raise InputError("the request body must be a JSON object with 'motion' (the motion as JSON) or 'yaml' (its YAML text)")
        if "yaml" in body:
            if not isinstance(body["yaml"], str):
                raise InputError("yaml must be the motion file's text")
            data = actions.parse_motion_yaml(body["yaml"], "motion")
        elif "motion" in body:
            data = body["motion"]
        elif "example" in body:
            data = actions.example_dict(str(body["example"]))
        else:
            raise InputError("the request body must have 'motion' (the motion as JSON), 'yaml' (its YAML text) or 'example'")
        return data, actions.validate_motion(data, "motion")

    async def json_body(request: Request) -> Any:
        if request.headers.get("content-type", "").split(";")[0].strip().lower() != "application/json":
            raise InputError("the request body must be JSON with Content-Type: application/json")
        raw = await request.body()
        if len(raw) > MAX_BODY_BYTES:
            raise InputError(f"the request body must be at most {MAX_BODY_BYTES // 1000} kB")
        try:
            return json.loads(raw or b"null")
        except (ValueError, RecursionError):
            raise InputError("the request body must be JSON") from None

    def job_view(jid: str) -> dict:
        job = ws.read_job(jid)
        job["result"] = ws.result(jid)
        job["files"] = ws.files(jid)
        return job

    def options_of(body: dict, kind: str) -> dict:
        """A job's options, checked by the CLI's own checks of casp place / casp dryrun."""
        return actions.check_options(kind, body.get("options"))

    def submit(kind: str, data: dict, motion, options: dict) -> dict:
        return runner.submit(kind, actions.motion_yaml(data), motion.name, options)

    @app.exception_handler(InputError)
    async def _input_error(request: Request, e: InputError):
        if isinstance(e, BusyError):
            return _err(429, str(e))
        return _err(422, str(e), field=forms.error_field(str(e)))

    @app.exception_handler(KeyError)
    async def _no_job(request: Request, e: KeyError):
        return _err(404, "no such job")

    @app.exception_handler(FileNotFoundError)
    async def _no_file(request: Request, e: FileNotFoundError):
        return _err(404, "no such file in this run")

    # ------------------------------------------------------------------ JSON API
    @app.get("/api/examples", tags=["motions"], summary="The bundled example motions")
    def api_examples() -> list[str]:
        return list(actions.examples())

    @app.get("/api/examples/{name}", tags=["motions"], summary="One example motion as JSON (the YAML's structure)")
    def api_example(name: str):
        return actions.example_dict(name)

    @app.post("/api/validate", tags=["motions"], summary="Validate a motion with the CLI's parser",
              description="Body: {\"motion\": {...}} or {\"yaml\": \"...\"}. 200 {ok, name, two_robot} or 422 {ok: false, error, field}.")
    async def api_validate(request: Request):
        data, m = motion_of(await json_body(request))
        return {"ok": True, "name": m.name, "two_robot": m.two_robot.mode if m.two_robot is not None else None,
                "load_paths": len(m.load_paths), "duration_s": m.duration}

    @app.post("/api/motion.yaml", tags=["motions"], summary="A motion as the YAML file casp reads")
    async def api_motion_yaml(request: Request):
        data, m = motion_of(await json_body(request))
        return PlainTextResponse(actions.motion_yaml(data), media_type="application/x-yaml",
                                 headers={"Content-Disposition": f'attachment; filename="{render.safe_filename(m.name)}.yaml"'})

    @app.post("/api/place", tags=["jobs"], status_code=202, summary="Check the placement (a job of kind place)",
              description="Body: a motion and \"options\" of casp place (safety, margin, prefer, snap, robot; docs/api.md).")
    async def api_place(request: Request):
        body = await json_body(request)
        data, m = motion_of(body)
        return JSONResponse(submit("place", data, m, options_of(body, "place")), status_code=202)

    @app.post("/api/jobs", tags=["jobs"], status_code=202, summary="Start a job: kind dryrun (default) or place",
              description="Body: {\"kind\": \"dryrun\", \"motion\"|\"yaml\"|\"example\": ..., \"options\": {...}}. Options of "
                          "kind dryrun (casp dryrun's): seed, simulate, velocity_scale, insert_speed, clamp_s, release_s, safety, "
                          "margin, prefer, snap, robot; of kind place (casp place's): safety, margin, prefer, snap, robot. "
                          "Checked by the CLI's own checks: 422 with the CLI's message and the field (docs/api.md).")
    async def api_submit(request: Request):
        body = await json_body(request)
        data, m = motion_of(body)
        kind = body.get("kind", "dryrun")
        if kind not in ("dryrun", "place"):
            raise InputError(f"kind must be one of dryrun, place, got {str(kind)[:40]!r}")
        return JSONResponse(submit(kind, data, m, options_of(body, kind)), status_code=202)

    @app.get("/api/jobs", tags=["jobs"], summary="Every job, newest first (filter: state, kind, verdict, q)")
    def api_jobs(state: str | None = None, kind: str | None = None, verdict: str | None = None, q: str | None = None,
                 sort: str = "created", desc: bool = True):
        return render.filter_jobs(ws.list_jobs(), state, kind, verdict, q, sort, desc)

    @app.get("/api/jobs/{jid}", tags=["jobs"], summary="A job: state, verdict, result, files")
    def api_job(jid: str):
        return job_view(jid)

    @app.get("/api/jobs/{jid}/progress", tags=["jobs"], summary="Progress lines from a byte offset")
    def api_progress(jid: str, offset: int = 0):
        lines, off = ws.progress(jid, max(0, offset))
        return {"lines": lines, "offset": off, "state": ws.read_job(jid)["state"]}

    @app.get("/api/jobs/{jid}/events", tags=["jobs"], summary="Server-sent events: progress, then the final state")
    async def api_events(jid: str, request: Request):
        ws.read_job(jid)

        async def stream():
            off, last, t_end = 0, None, time.time() + 3600
            while time.time() < t_end:
                if await request.is_disconnected():
                    return
                lines, off = ws.progress(jid, off)
                for ln in lines:
                    yield f"event: progress\ndata: {json.dumps(ln)}\n\n"
                job = ws.read_job(jid)
                if job["state"] != last:
                    last = job["state"]
                    yield f"event: state\ndata: {json.dumps({'state': last, 'verdict': job.get('verdict')})}\n\n"
                if is_terminal(job["state"]):
                    yield "event: end\ndata: {}\n\n"
                    return
                await asyncio.sleep(0.3)

        return StreamingResponse(stream(), media_type="text/event-stream", headers={"Cache-Control": "no-store"})

    @app.post("/api/jobs/{jid}/cancel", tags=["jobs"], summary="Cancel a queued or running job")
    def api_cancel(jid: str):
        return runner.cancel(jid)

    @app.post("/api/jobs/{jid}/rerun", tags=["jobs"], status_code=202, summary="Run a job's motion again (a new job)")
    def api_rerun(jid: str):
        return JSONResponse(runner.rerun(jid), status_code=202)

    @app.get("/api/jobs/{jid}/placement", tags=["results"], summary="The placement (casp place --json) of a job")
    def api_placement(jid: str):
        return JSONResponse(json.loads(ws.file(jid, "placement.json").read_text(encoding="utf-8")))

    @app.get("/api/jobs/{jid}/motion.yaml", tags=["results"], summary="The job's motion as submitted")
    def api_job_motion(jid: str):
        return PlainTextResponse((ws.job_dir(jid) / "motion.yaml").read_text(encoding="utf-8"), media_type="application/x-yaml")

    @app.get("/api/jobs/{jid}/files", tags=["results"], summary="The run's files")
    def api_files(jid: str):
        return ws.files(jid)

    @app.get("/api/jobs/{jid}/files/{name}", tags=["results"], summary="One file of the run")
    def api_file(jid: str, name: str, download: bool = False):
        p = ws.file(jid, name)
        headers = {}
        if p.suffix.lower() in (".html", ".htm", ".svg"):  # its own opaque origin: no access to the app
            headers["Content-Security-Policy"] = "sandbox allow-scripts"
        if download or p.suffix.lower() not in (".html", ".png", ".md", ".json", ".csv", ".pdf", ".svg", ".txt"):
            return FileResponse(p, filename=p.name, headers=headers)
        media = {".md": "text/markdown; charset=utf-8", ".csv": "text/csv; charset=utf-8", ".txt": "text/plain; charset=utf-8"}
        return FileResponse(p, media_type=media.get(p.suffix.lower()), headers=headers)

    @app.get("/api/jobs/{jid}/zip", tags=["results"], summary="The whole run as a zip")
    def api_zip(jid: str):
        job = ws.read_job(jid)
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            z.write(ws.job_dir(jid) / "motion.yaml", "motion.yaml")
            for f in ws.files(jid):
                z.write(ws.file(jid, f["name"]), f["name"])
        name = render.safe_filename(f"{job.get('motion', 'run')}_{jid}")
        return Response(buf.getvalue(), media_type="application/zip",
                        headers={"Content-Disposition": f'attachment; filename="{name}.zip"'})

    # ------------------------------------------------------------------ pages
    def page(request: Request, name: str, status: int = 200, **ctx):
        return templates.TemplateResponse(request, name, {"plan": plan, **ctx}, status_code=status)

    @app.get("/favicon.ico", include_in_schema=False)
    def favicon():
        return FileResponse(HERE / "static" / "favicon.svg", media_type="image/svg+xml")

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    def page_runs(request: Request, state: str | None = None, kind: str | None = None, verdict: str | None = None,
                  q: str | None = None, sort: str = "created", desc: bool = True):
        jobs = render.filter_jobs(ws.list_jobs(), state, kind, verdict, q, sort, desc)
        return page(request, "runs.html", jobs=jobs, f={"state": state or "", "kind": kind or "", "verdict": verdict or "",
                                                        "q": q or "", "sort": sort, "desc": desc})

    def form_page(request: Request, data: dict, error: str | None = None, status: int = 200, note: str | None = None, partial=False,
                  form: dict | None = None):
        view = forms.motion_view(data)
        ctx = {"v": view, "error": error, "error_field": forms.error_field(error) if error else None, "note": note,
               "forms": forms, "o": forms.options_view(form)}
        return page(request, "form_body.html" if partial else "form.html", status=status, **ctx)

    @app.get("/new", response_class=HTMLResponse, include_in_schema=False)
    def page_new(request: Request, example: str | None = None, job: str | None = None):
        opts = None
        if example:
            data = actions.example_dict(example)
            note = f"started from the bundled example {example}"
        elif job:
            data = actions.parse_motion_yaml((ws.job_dir(job) / "motion.yaml").read_text(encoding="utf-8"))
            note = f"the motion of run {job}"
            opts = forms.options_form_of_job(ws.read_job(job).get("options") or {})
        else:
            data, note = forms.blank_motion(), None
        return form_page(request, data, note=note, form=opts)

    async def form_data(request: Request) -> dict[str, str]:
        f = await request.form()
        return {k: v for k, v in f.items() if isinstance(v, str)}

    @app.post("/ui/form", response_class=HTMLResponse, include_in_schema=False)
    async def ui_form(request: Request):
        """The form re-rendered after an edit (add/remove a load path, set, criterion) or a check."""
        f = await form_data(request)
        data = forms.form_to_motion(f)
        op = f.get("op", "validate")
        lps = data["load_paths"]
        try:
            if op == "add_path":
                lps.append(forms.blank_motion()["load_paths"][0])
            elif op.startswith("del_path:"):
                lps.pop(int(op.split(":")[1]))
            elif op.startswith("add_set:"):
                lps[int(op.split(":")[1])]["termination"].append([{"type": "distance", "value": ""}])
            elif op.startswith("add_crit:"):
                i, s = (int(x) for x in op.split(":")[1].split("-"))
                lps[i]["termination"][s].append({"type": "force", "value": ""})
            elif op.startswith("del_crit:"):
                i, s, c = (int(x) for x in op.split(":")[1].split("-"))
                lps[i]["termination"][s].pop(c)
                if not lps[i]["termination"][s]:
                    lps[i]["termination"].pop(s)
        except (ValueError, IndexError):
            pass
        error = None
        if op == "validate":
            try:
                actions.validate_motion(data, "motion")
            except InputError as e:
                error = str(e)
        return form_page(request, data, error=error, note="valid: ready to check and run" if op == "validate" and not error else None,
                         partial=True, form=f)

    @app.post("/ui/upload", response_class=HTMLResponse, include_in_schema=False)
    async def ui_upload(request: Request):
        f = await request.form()
        up = f.get("file")
        if up is None or isinstance(up, str):
            return form_page(request, forms.blank_motion(), error="choose a motion YAML file to upload", status=422)
        raw = await up.read(actions.MAX_MOTION_BYTES + 1)
        name = Path(up.filename or "upload.yaml").name[:100]
        try:
            if len(raw) > actions.MAX_MOTION_BYTES:
                raise InputError(f"{name}: larger than {actions.MAX_MOTION_BYTES // 1_000_000} MB; not a motion file")
            try:
                text = raw.decode("utf-8")
            except UnicodeDecodeError as e:
                raise InputError(f"{name}: not a motion file: not UTF-8 text (byte {e.start})") from None
            data = actions.parse_motion_yaml(text, name)
            if not isinstance(data, dict):
                actions.validate_motion(data, name)
        except InputError as e:
            return form_page(request, forms.blank_motion(), error=str(e), status=422)
        err = None
        try:
            actions.validate_motion(data, "motion")
        except InputError as e:
            err = str(e)
        return form_page(request, data, error=err, note=f"read from {name}")

    @app.post("/ui/download", include_in_schema=False)
    async def ui_download(request: Request):
        data = forms.form_to_motion(await form_data(request))
        try:
            m = actions.validate_motion(data, "motion")
        except InputError as e:
            return _err(422, str(e), field=forms.error_field(str(e)))
        return PlainTextResponse(actions.motion_yaml(data), media_type="application/x-yaml",
                                 headers={"Content-Disposition": f'attachment; filename="{render.safe_filename(m.name)}.yaml"'})

    @app.post("/ui/submit", response_class=HTMLResponse, include_in_schema=False)
    async def ui_submit(request: Request):
        f = await form_data(request)
        data = forms.form_to_motion(f)
        kind = "place" if f.get("op") == "place" else "dryrun"
        try:
            m = actions.validate_motion(data, "motion")
            opts = actions.check_options(kind, forms.options_of_form(f, kind))
            job = submit(kind, data, m, opts)
        except InputError as e:
            status = 429 if isinstance(e, BusyError) else 200
            return form_page(request, data, error=str(e), partial=True, status=status, form=f)
        return Response(status_code=204, headers={"HX-Redirect": f"/jobs/{job['id']}"})

    @app.post("/ui/suggest/{jid}/{k}", include_in_schema=False)
    def ui_suggest(jid: str, k: int):
        """Apply suggestion k of a placement job and check again: a new place job."""
        pj = json.loads(ws.file(jid, "placement.json").read_text(encoding="utf-8"))
        sugs = pj.get("suggestions") or []
        if not 0 <= k < len(sugs):
            raise InputError(f"suggestion must be in 0..{len(sugs) - 1}, got {k}")
        data = actions.parse_motion_yaml((ws.job_dir(jid) / "motion.yaml").read_text(encoding="utf-8"))
        data = actions.apply_suggestion(data, sugs[k])
        m = actions.validate_motion(data, "motion")
        job = submit("place", data, m, ws.read_job(jid).get("options") or {})
        return RedirectResponse(f"/jobs/{job['id']}", status_code=303)

    @app.post("/ui/jobs/{jid}/{what}", include_in_schema=False)
    def ui_job_action(jid: str, what: str):
        if what == "cancel":
            runner.cancel(jid)
            return RedirectResponse(f"/jobs/{jid}", status_code=303)
        if what == "rerun":
            return RedirectResponse(f"/jobs/{runner.rerun(jid)['id']}", status_code=303)
        if what == "dryrun":  # the dry run of a checked motion
            text = (ws.job_dir(jid) / "motion.yaml").read_text(encoding="utf-8")
            old = ws.read_job(jid)
            opts = actions.dryrun_options_of_check(old.get("options") or {}) if old.get("kind") == "place" else {"simulate": True}
            job = runner.submit("dryrun", text, old.get("motion", ""), opts)
            return RedirectResponse(f"/jobs/{job['id']}", status_code=303)
        return _err(404, "no such action")

    @app.get("/jobs/{jid}", response_class=HTMLResponse, include_in_schema=False)
    def page_job(request: Request, jid: str):
        job = job_view(jid)
        ctx: dict[str, Any] = {"job": job}
        names = {f["name"] for f in job["files"]}
        if "placement.json" in names:
            pj = json.loads(ws.file(jid, "placement.json").read_text(encoding="utf-8"))
            ctx["placement"] = pj
            ctx["field_svg"] = render.field_svg(plan, pj, _footprint(jid))
            ctx["margin_svg"] = render.margin_svg(pj)
        if "report.md" in names:
            text = ws.file(jid, "report.md").read_text(encoding="utf-8")
            ctx["report_html"] = render.markdown(text)
            first = next((ln for ln in text.splitlines() if ln.startswith(("**GO**", "**NO-GO**"))), None)
            ctx["verdict_html"] = render.markdown(first) if first else None
        ctx["krl"] = [(n, render.krl_html(ws.file(jid, n).read_text(encoding="utf-8", errors="replace")))
                      for n in sorted(names) if n.endswith((".src", ".dat"))]
        ctx["names"] = names
        ctx["progress"] = ws.progress(jid, 0)[0][-200:]
        return page(request, "job.html", **ctx)

    def _footprint(jid: str):
        try:
            fx = actions.parse_motion_yaml((ws.job_dir(jid) / "motion.yaml").read_text(encoding="utf-8")).get("fixture") or {}
            return tuple(float(v) for v in fx["footprint_m"][:2])
        except (InputError, OSError, KeyError, TypeError, ValueError, AttributeError):
            return None

    @app.get("/compare", response_class=HTMLResponse, include_in_schema=False)
    def page_compare(request: Request, a: str, b: str):
        cols = []
        for jid in (a, b):
            job = job_view(jid)
            names = {f["name"] for f in job["files"]}
            rep = render.markdown(ws.file(jid, "report.md").read_text(encoding="utf-8")) if "report.md" in names else None
            pj = json.loads(ws.file(jid, "placement.json").read_text(encoding="utf-8")) if "placement.json" in names else {}
            try:
                md = actions.parse_motion_yaml((ws.job_dir(jid) / "motion.yaml").read_text(encoding="utf-8"))
            except (InputError, OSError):
                md = {}
            cols.append({"job": job, "names": names, "report_html": rep, "facts": render.compare_facts(job, pj, md)})
        keys = list(dict.fromkeys(k for c in cols for k in c["facts"]))
        rows = [(k, [c["facts"].get(k, "") for c in cols]) for k in keys]
        return page(request, "compare.html", cols=cols, rows=rows)

    return app
