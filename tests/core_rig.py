"""Drive a FlightCore by hand in tests: requests in, replies out, on a virtual clock.

CoreRig steps the core exactly as the shells do (holofc.daemon.loop, holofc.sim.lockstep):
one CoreInput per tick, the uC link's bytes reported written, param/save done as the
daemon's worker does it (save_params with the config protected).
"""

from __future__ import annotations

import json

from holofc.core.inout import CoreInput, Request
from holofc.core.pipeline import FlightCore
from holofc.daemon.params_tx import save_params
from holofc.params import ParamError

PERIOD_NS = 2_000_000


class CoreRig:
    def __init__(self, core: FlightCore):
        self.core = core
        self.inp = CoreInput()
        self.t_ns = 0
        self.tick = 0
        self.rid = 0
        self.tx = []        # (t_ns, bytes) the core sent to the uC board
        self.events = []
        self.out = None

    def step(self, n: int = 1, written: int = 1):
        for _ in range(n):
            out = self.core.step(self.t_ns, self.tick, 0, self.inp)
            self.out = out
            self.inp.clear()
            if out.uc_tx:
                self.tx.append((self.t_ns, out.uc_tx))
                self.inp.uc_written = written
            self.events.extend(out.events)
            self._replies = list(out.replies)
            self._saves = list(out.saves)
            self.t_ns += PERIOD_NS
            self.tick += 1
        return self.out

    def ask(self, path: str, obj=None, raw: bytes | None = None):
        """One request as a Zenoh query carries it; the reply object, as on the wire."""
        self.rid += 1
        payload = raw if raw is not None else (None if obj is None else json.dumps(obj).encode())
        self.inp.requests.append(Request(self.rid, path, payload))
        self.step()
        for rid, obj_ in self._replies:
            if rid == self.rid:
                return json.loads(json.dumps(obj_))
        for rid, params, p in self._saves:  # the daemon's worker: Daemon._save
            if rid == self.rid:
                try:
                    save_params(params, p, protect=(self.core.cfg.source,))
                    return {"ok": True, "path": p, "reason": ""}
                except (OSError, ParamError) as exc:
                    why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
                    return {"ok": False, "path": p, "reason": f"cannot write {p}: {why}"}
        raise AssertionError(f"no reply to {path}")
