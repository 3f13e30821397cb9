"""``prosim serve``: the web editor and the action-tag QA tool (FastAPI + uvicorn, localhost by default)."""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from prosim.errors import ConfigError

log = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "serve",
        help="run the web prompt editor and the action-tag QA tool",
        description="Serve the prompt editor (/) and the action-tag QA tool (/qa). Binds to 127.0.0.1 by "
        "default; pass --host 0.0.0.0 only on a trusted network (there is no authentication).",
    )
    parser.add_argument("--host", default="127.0.0.1", help="bind address (default 127.0.0.1)")
    parser.add_argument("--port", type=int, default=8000, help="port (default 8000)")
    parser.add_argument(
        "--data",
        default=None,
        help="scene source: a native cache dir, WOMD TFRecord, ... (default: the embedded scenes)",
    )
    parser.add_argument(
        "--model",
        default="default",
        help="policy for rollouts, any name `prosim simulate --model` accepts (default: the packaged "
        "checkpoint, else IDM)",
    )
    parser.add_argument(
        "--qa-db",
        type=Path,
        default=Path("prosim_qa.sqlite"),
        help="SQLite file for QA verdicts (default ./prosim_qa.sqlite)",
    )
    parser.add_argument("--device", default="cpu", help="torch device (default cpu)")
    parser.add_argument(
        "--allow-host",
        action="append",
        default=[],
        metavar="NAME",
        help="also answer requests whose Host header names NAME (repeatable; the default "
        "is 127.0.0.1, localhost, ::1 and the --host address). Other host names are "
        "refused, which blocks DNS-rebinding pages",
    )
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from prosim.server import ServerConfig, create_app
    from prosim.server.guard import LOCAL_HOSTS

    if not 0 < args.port < 65536:
        raise ConfigError(f"--port must be in 1..65535, got {args.port}", field="port")
    hosts = [*LOCAL_HOSTS, *([] if args.host in ("0.0.0.0", "::") else [args.host]), *args.allow_host]
    app = create_app(
        ServerConfig(
            data=args.data,
            model=args.model,
            qa_db=args.qa_db,
            device=args.device,
            allowed_hosts=tuple(dict.fromkeys(hosts)),
        )
    )
    print(f"prosim editor on http://{args.host}:{args.port}/  (QA tool: /qa)")
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning")
    return 0
