"""The door of `holofc view`: who may connect, from which page, and what each may do.

The Foxglove server of foxglove-sdk (View's inner server) tells its listener only a client's
number: no headers, no way to refuse a connection. So the view listens through this gate,
a WebSocket relay on the public port (ViewConfig.host:port), and the inner server sits on an
ephemeral loopback port:

- **Origin.** A browser names the page that opens a WebSocket in its Origin header, and any
  page may open one to ws://127.0.0.1 (the same-origin policy does not cover WebSockets).
  A request with an Origin that is not in ViewConfig.origins (default: the Foxglove web
  app, https://app.foxglove.dev) is refused with 403 before any byte of the protocol. A
  client that sends no Origin is not a browser page (Foxglove desktop, the tests' client).
- **A secret.** The URL carries a token, `ws://host:port/?token=T` (or an `Authorization:
  Bearer T` header); no token or a wrong one: 401. The tokens are files in the 0700 run
  directory (holofc.io.zenoh_session.run_dir, the daemon's local socket's): 0600, made on
  the first start and kept (a saved Foxglove connection goes on working), read by this
  user only: another local user cannot read them, as it cannot reach the daemon's socket.
- **Roles, the Zenoh ACL's** (deploy/zenoh-onboard.json5): `operator` (view-operator.token)
  is the ACL's "ground" subject: it may read parameters and set them (param/set, the only
  command surface of the view); `viewer` (view-viewer.token) is the ACL's "anyone": it
  subscribes to the channels and reads parameters, and every set it sends is refused.
  The gate tells the inner server an operator's connection by a login it sends first, in
  the protocol itself (a setParameters of LOGIN_PARAM with a secret that lives in this
  process's memory only); the inner server refuses every set from a connection that has
  not logged in. A local user who finds the inner port and connects to it directly can
  read the telemetry but not set anything.

**Subprotocols.** foxglove-sdk's server accepts only `foxglove.sdk.v1` (HTTP 400 for
anything else); Foxglove Studio before the SDK, foxglove_bridge 0.x and Lichtblick before
its PR #819 offer only `foxglove.websocket.v1`. The two names are one protocol (the
ws-protocol v1 spec; Foxglove's discussion #1131, quoted in lichtblick#819: "currently
this subprotocol is identical to foxglove.websocket.v1"), so the gate accepts either
name from the client and always speaks `foxglove.sdk.v1` to the inner server, passing
the frames as they are (tests/test_ground_view.py speaks both).

Every refusal is counted (View.counters: gate_refused_origin, gate_refused_token,
param_refused_role) and logged on /holofc/events for the connections it reaches.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import os
import secrets
import stat
import threading
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from websockets.typing import Subprotocol

__all__ = ["ROLES", "TOKEN_FILES", "DEFAULT_ORIGINS", "LOGIN_PARAM", "SUBPROTOCOLS",
           "INNER_SUBPROTOCOL", "load_tokens", "token_path", "Gate"]

ROLES = ("operator", "viewer")
TOKEN_FILES = {"operator": "view-operator.token", "viewer": "view-viewer.token"}
DEFAULT_ORIGINS = ("https://app.foxglove.dev",)
LOGIN_PARAM = "holofc.view.login"     # the gate's login to the inner server (never listed)
_LOGIN_ID = "holofc-gate-login"
#: the names a client may offer (the first it offers of these is chosen, websockets'
#: rule), and the one the inner foxglove-sdk server speaks (module doc, "Subprotocols")
SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
INNER_SUBPROTOCOL = "foxglove.sdk.v1"


def token_path(role: str, directory: str | Path | None = None) -> Path:
    from holofc.io.zenoh_session import run_dir

    return Path(directory if directory is not None else run_dir()) / TOKEN_FILES[role]


def load_tokens(directory: str | Path | None = None) -> dict[str, str]:
    """{role: token} from the run directory, each made (0600, 256 random bits) if absent.
    LocalTransportError (an OSError) if the directory is not private; ValueError if a
    token file is someone else's, open to others, or empty."""
    from holofc.io.zenoh_session import ensure_private_dir, run_dir

    d = ensure_private_dir(Path(directory) if directory is not None else run_dir())
    out = {}
    for role in ROLES:
        p = d / TOKEN_FILES[role]
        try:
            fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW, 0o600)
        except FileExistsError:
            pass
        else:
            with os.fdopen(fd, "w") as f:
                f.write(secrets.token_urlsafe(32) + "\n")
        st = os.lstat(p)
        if not stat.S_ISREG(st.st_mode) or st.st_uid != os.geteuid() or st.st_mode & 0o077:
            raise ValueError(f"view token {p}: must be a regular file of uid {os.geteuid()} "
                             f"with mode 0600 (is {stat.S_IMODE(st.st_mode):04o}, uid "
                             f"{st.st_uid})")
        tok = p.read_text().strip()
        if len(tok) < 16:
            raise ValueError(f"view token {p}: empty or too short (delete it to make a new one)")
        out[role] = tok
    return out


class Gate:
    """The relay on the public port (module doc). counters: the View's Counter."""

    def __init__(self, host: str, port: int, inner_port: int, tokens: dict[str, str],
                 origins, login_secret: str, counters, on_refuse=None):
        self.host, self.inner_port = host, inner_port
        self.tokens = dict(tokens)
        self.origins = frozenset(origins)
        self.login_secret = login_secret
        self.counters = counters
        self.on_refuse = on_refuse or (lambda msg: None)
        self._roles: dict[int, str] = {}
        self._loop = asyncio.new_event_loop()
        self._server = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(port,), name="view-gate",
                                        daemon=True)
        self._thread.start()
        self._ready.wait(10.0)
        if self._error is not None:
            raise self._error
        if self._server is None:
            raise RuntimeError("the view's gate did not start")

    @property
    def port(self) -> int:
        if self._server is None:
            raise RuntimeError("the view's gate is not started")
        return self._server.sockets[0].getsockname()[1]

    # -- the decision, on the HTTP upgrade request ------------------------------------------
    def role_of(self, path: str, headers) -> tuple[str | None, int, str]:
        """(role, 0, "") if the request may connect, else (None, HTTP status, reason)."""
        origin = headers.get("Origin")
        if origin is not None and origin not in self.origins:
            self.counters["gate_refused_origin"] += 1
            return None, 403, f"Origin {origin!r} is not allowed (ViewConfig.origins)"
        token = None
        auth = headers.get("Authorization") or ""
        if auth.startswith("Bearer "):
            token = auth[7:].strip()
        else:
            q = parse_qs(urlsplit(path).query).get("token")
            token = q[0] if q else None
        if token:
            for role, tok in self.tokens.items():
                if hmac.compare_digest(token.encode(), tok.encode()):
                    return role, 0, ""
        self.counters["gate_refused_token"] += 1
        return None, 401, ("a token is needed: ws://host:port/?token=<the contents of "
                           f"{TOKEN_FILES['operator']} or {TOKEN_FILES['viewer']} in the "
                           "holofc run directory>")

    async def _process_request(self, connection, request):
        role, status, why = self.role_of(request.path, request.headers)
        if role is None:
            self.on_refuse(f"view: connection refused ({status}): {why}")
            return connection.respond(status, why + "\n")
        self._roles[id(connection)] = role
        return None

    # -- the relay ----------------------------------------------------------------------
    async def _handler(self, ws) -> None:
        from websockets.asyncio.client import connect

        role = self._roles.pop(id(ws), "viewer")
        self.counters[f"gate_{role}"] += 1
        # The client's name for the protocol (SUBPROTOCOLS) was agreed in the handshake;
        # the inner server (foxglove-sdk >= 0.2x) accepts only INNER_SUBPROTOCOL. The two
        # names are one wire format (module doc), so the relay passes frames unchanged.
        self.counters[f"gate_subprotocol_{ws.subprotocol}"] += 1
        try:
            inner = await connect(f"ws://127.0.0.1:{self.inner_port}",
                                  subprotocols=[Subprotocol(INNER_SUBPROTOCOL)], max_size=None,
                                  open_timeout=5.0)
        except Exception as exc:  # noqa: BLE001 - told to the client by the close
            await ws.close(1011, f"inner server: {type(exc).__name__}")
            return
        try:
            if role == "operator":
                await inner.send(json.dumps({"op": "setParameters", "id": _LOGIN_ID,
                                             "parameters": [{"name": LOGIN_PARAM,
                                                             "value": self.login_secret}]}))
                # what the inner server says before the login's answer goes to the client;
                # the answer itself does not (the client did not ask)
                while True:
                    m = await inner.recv()
                    if isinstance(m, str) and _LOGIN_ID in m:
                        try:
                            if json.loads(m).get("id") == _LOGIN_ID:
                                break
                        except ValueError:
                            pass
                    await ws.send(m)

            async def pipe(a, b):
                async for m in a:
                    await b.send(m)

            tasks = [asyncio.ensure_future(pipe(ws, inner)), asyncio.ensure_future(pipe(inner, ws))]
            done, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
            for t in pending:
                t.cancel()
        except Exception:  # noqa: BLE001 - a connection that ends mid-message
            pass
        finally:
            await inner.close()
            await ws.close()

    # -- the thread ---------------------------------------------------------------------
    def _run(self, port: int) -> None:
        from websockets.asyncio.server import serve

        asyncio.set_event_loop(self._loop)

        async def main():
            try:
                self._server = await serve(
                    self._handler, self.host, port, process_request=self._process_request,
                    subprotocols=list(SUBPROTOCOLS),
                    max_size=None, compression=None)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the constructor
                self._error = exc
                self._ready.set()
                return
            self._ready.set()
            await self._server.wait_closed()

        try:
            self._loop.run_until_complete(main())
        finally:
            self._loop.close()

    def close(self) -> None:
        if self._server is not None and self._loop.is_running():
            self._loop.call_soon_threadsafe(self._server.close)
        self._thread.join(5.0)
