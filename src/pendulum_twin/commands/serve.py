"""``pendulum-twin serve``: the remote lab, the twin and the rig in a browser (docs/remote-lab.md).

``--virtual`` gives each visitor a virtual rig of their own; ``--port DEVICE`` serves the
real rig beside this machine (the gateway).  The page is at ``http://HOST:PORT/``, the
instructor's list at ``/rigs``, the websocket at ``/ws``.  On an address other than
loopback, driving needs the operator token (made at start and printed once, or read from
``--token-file``); everyone else watches.
"""

from __future__ import annotations

import ipaddress
import secrets
import sys
from pathlib import Path

from ..checks import positive
from ..errors import InputError, LinkError
from ._options import add_param_options, params_from_args


def add_arguments(parser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument("--virtual", action="store_true", help="a virtual rig for each visitor (the fully virtual lab)")
    src.add_argument("--relay", action="store_true",
                     help="a hub: no rig of its own; gateways publish theirs to it (serve --port DEVICE --hub "
                          "ws://HUB/publish) and it serves them to viewers elsewhere")
    src.add_argument("--port", metavar="DEVICE",
                     help="the rig's serial port (the gateway beside it): /dev/ttyUSB0, COM3, a virtual "
                          "rig's /dev/pts/N or socket://HOST:PORT")
    parser.add_argument("--hub", metavar="URL",
                        help="--port: also publish the rig to the hub at URL (ws://HOST:PORT/publish; reconnected "
                             "with backoff); the loop, the guard and the recorder stay here")
    parser.add_argument("--hub-token-file", metavar="FILE", help="--hub: the hub's operator token")
    parser.add_argument("--listen", default="127.0.0.1:8000", metavar="HOST:PORT",
                        help="where to serve (default 127.0.0.1:8000: this machine only; any other address "
                             "needs the operator token to drive)")
    parser.add_argument("--token-file", metavar="FILE",
                        help="the operator token (one line, at least 16 characters); default: one made at "
                             "start and printed once (on a loopback address without it: anyone may drive)")
    parser.add_argument("--allow-origin", action="append", default=[], metavar="URL",
                        help="another origin whose pages may open the websocket (default: the page's own)")
    parser.add_argument("--firmware", choices=("letters", "millis"), default="letters",
                        help="the rig's firmware (default letters)")
    parser.add_argument("--baud", type=int, default=115200, help="--port: the baud rate (default 115200)")
    parser.add_argument("--max-rigs", type=int, default=20, metavar="N",
                        help="--virtual: at most N rigs at once (default 20)")
    parser.add_argument("--session-limit", type=float, default=1800.0, metavar="S",
                        help="--virtual: a visitor's rig is closed after S s (default 1800)")
    parser.add_argument("--grace", type=float, default=10.0, metavar="S",
                        help="--virtual: a rig whose visitor left waits S s for them (a page reload; default 10)")
    parser.add_argument("--max-record", type=float, default=1800.0, metavar="S",
                        help="a recording stops after S s of samples (default 1800)")
    parser.add_argument("--glitch-rate", type=float, default=0.0, metavar="R",
                        help="--virtual: probability per sample of an I2C read failure (default 0)")
    parser.add_argument("--seed", type=int, default=None, help="--virtual: seed of the rigs' sensor noise")
    add_param_options(parser)


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not sep or not host or not 0 <= number <= 65535:
        raise LinkError(f"--listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:8000 (port 0: a free one)")
    return host, number


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def read_token(path: str) -> str:
    from ..inputs import open_text
    with open_text(path, "the operator token", max_bytes=4096, argument="token_file") as fh:
        token = fh.read().strip()
    if len(token) < 16 or not token.isprintable() or " " in token:
        raise InputError(f"--token-file {path}: the token is {len(token)} characters; expected one line of at "
                         "least 16 printable characters without spaces")
    return token


def run(args) -> int:
    from ..errors import require
    require("starlette", "web")
    uvicorn = require("uvicorn", "web")
    from ..web.app import Lab, create_app
    from ..web.protocol import MAX_FRAME
    from ..web import station

    host, port = parse_listen(args.listen)
    positive("--session-limit", args.session_limit, unit="s", error=LinkError)
    positive("--max-record", args.max_record, unit="s", error=LinkError)
    positive("--grace", args.grace, unit="s", allow_zero=True, error=LinkError)
    if args.max_rigs < 1:
        raise LinkError(f"--max-rigs {args.max_rigs}: expected at least 1")
    if args.hub and not args.port:
        raise LinkError("--hub publishes the rig of --port to a hub; give --port DEVICE")
    if args.hub and not args.hub.startswith(("ws://", "wss://")):
        raise LinkError(f"--hub {args.hub!r}: expected a websocket URL, ws://HOST:PORT/publish")
    params = params_from_args(args)
    token = read_token(args.token_file) if args.token_file else None
    hub_token = read_token(args.hub_token_file) if args.hub_token_file else None
    if token is None and not is_loopback(host):
        token = secrets.token_urlsafe(18)
        print(f"operator token (shown once; open http://{host}:{port}/#token={token} to drive): {token}",
              flush=True)
    rows = int(args.max_record / 0.025)
    shown_host = f"[{host}]" if ":" in host else host
    holder = {}

    def make_virtual(context_url, folder):
        from ..device.rig import RigModel
        model = RigModel(params, firmware=args.firmware, glitch_rate=args.glitch_rate, seed=args.seed)
        return station.VirtualStation(model, context_url, folder, params=params, max_record_rows=rows)

    config = uvicorn.Config(None, host=host, port=port, ws_max_size=MAX_FRAME, access_log=False,
                            log_level="warning", ws="auto")
    server = uvicorn.Server(config)

    # the port is known only once bound (port 0): the lab gets its base URL then
    def build():
        base = f"http://{shown_host}:{holder['port']}"
        gateway = None
        if args.port:
            gateway = station.SerialStation(args.port, params, args.firmware, base + "/context.jsonld",
                                            Path(holder["folder"]), baud=args.baud, max_record_rows=rows,
                                            name="rig")
        return Lab(params, make_station=make_virtual if args.virtual else None, gateway=gateway, token=token,
                   allowed_origins=args.allow_origin, max_rigs=args.max_rigs if args.virtual or args.relay else 1,
                   session_limit=args.session_limit, grace=args.grace, base_url=base, relay=args.relay,
                   hub_url=args.hub, hub_token=hub_token)

    import socket
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    sock = socket.socket(family)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
        sock.listen(128)  # connections wait from here on, while the rest starts
    except OSError as exc:
        raise LinkError(f"--listen {args.listen}: cannot listen there ({exc.strerror})") from None
    holder["port"] = sock.getsockname()[1]
    station.warm_up(params, args.firmware)  # the first visitor's samples are not late
    import threading
    threading.Thread(target=station.warm_up_controller, args=(params, args.firmware), daemon=True,
                     name="warm-up g").start()  # the first g is not a long wait
    import tempfile
    with tempfile.TemporaryDirectory(prefix="pendulum-twin-gateway-") as folder:
        holder["folder"] = folder
        lab = build()
        config.app = create_app(lab)
        print(f"http://{shown_host}:{holder['port']}/", flush=True)
        what = ("a virtual rig per visitor" if args.virtual else "a hub for gateways (/publish)" if args.relay
                else f"the rig on {args.port}" + (f", published to {args.hub}" if args.hub else ""))
        print(f"serve: the remote lab ({what}"
              f", {args.firmware} firmware) at http://{shown_host}:{holder['port']}/ (instructor: /rigs); "
              + ("anyone on this machine may drive" if token is None else "driving needs the operator token")
              + "; Ctrl-C to stop", file=sys.stderr, flush=True)
        try:
            server.run(sockets=[sock])
        except KeyboardInterrupt:
            pass
        finally:
            lab.close()
    return 0
