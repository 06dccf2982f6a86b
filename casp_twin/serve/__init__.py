"""``casp serve``: the lab's local web app (FastAPI on uvicorn, Jinja2 pages with htmx).

Binds to 127.0.0.1 by default; any other address needs a token (``--token`` or
``--token-file``), compared in constant time on every request and never logged or shown.
The app's runs live in a workspace folder (``--workspace``, default ``./casp-workspace``).
"""

from __future__ import annotations

import ipaddress
import os
import secrets
from pathlib import Path

from ..errors import InputError

LOOPBACK_NAMES = ("localhost",)


def is_loopback(host: str) -> bool:
    if host in LOOPBACK_NAMES:
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_token(token: str | None, token_file: str | None) -> str | None:
    if token is not None and token_file is not None:
        raise InputError("--token and --token-file: give one of them")
    if token_file is not None:
        try:
            token = Path(token_file).read_text(encoding="utf-8").strip().splitlines()[0].strip()
        except (OSError, UnicodeDecodeError, IndexError):
            raise InputError(f"--token-file {token_file}: cannot read a token (one line of text)") from None
    if token is None:
        token = os.environ.get("CASP_SERVE_TOKEN") or None
    if token is not None and (len(token) < 16 or not token.isprintable() or " " in token):
        raise InputError("--token must be at least 16 printable characters without spaces (e.g. python -c 'import secrets; print(secrets.token_urlsafe())')")
    return token


def check_bind(host: str, token: str | None) -> None:
    if not is_loopback(host) and token is None:
        raise InputError(f"--host {host}: binding to an address other than loopback needs --token or --token-file "
                         "(anyone on the network could start jobs)")


def serve(args) -> int:
    """Run the app until Ctrl-C; the workers die with it."""
    import uvicorn

    from .app import create_app

    token = read_token(args.token, args.token_file)
    check_bind(args.host, token)
    if not 0 < args.port < 65536:
        raise InputError(f"--port must be in 1..65535, got {args.port}")
    if not 1 <= args.workers <= 8:
        raise InputError(f"--workers must be in 1..8 (dry runs at once), got {args.workers}")
    if not 0 <= args.max_queued <= 1000:
        raise InputError(f"--max-queued must be in 0..1000, got {args.max_queued}")
    ws = Path(args.workspace)
    try:
        ws.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--workspace {args.workspace}: cannot create it: {e.strerror or e}") from None
    app = create_app(ws, cell=args.cell, token=token, max_running=args.workers, max_queued=args.max_queued)
    host = f"[{args.host}]" if ":" in args.host else args.host
    print(f"casp serve: http://{host}:{args.port}/ (workspace {ws.resolve()}; the API at /docs)"
          + ("; open it with ?token=<your token>" if token else ""), flush=True)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", access_log=False)
    return 0


def new_token() -> str:
    return secrets.token_urlsafe(24)


__all__ = ["check_bind", "is_loopback", "read_token", "serve"]

