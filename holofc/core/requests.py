"""Ground requests of the flight core: commands, parameter transactions, shutdown.

GroundRequests is the host of holofc.daemon.services (which parses and words the
replies): it decides, on the tick's health, at the tick boundary between the inputs and
the supervisor (holofc.core.pipeline, "requests"). A parameter set takes effect at one
tick boundary, or not at all (holofc.daemon.params_tx); in flight its gains go in over
a blend (GainBlend), which this object holds and steps every tick.

In flight a set's closed-loop margins are checked (params_tx.flight_check: 1.5-3 ms
quiet before the tilt pulse; 6-70 ms with it at load 7.6, measured) off the tick, on
the services' CheckWorker thread. The core
takes the verdict CHECK_S (50 ticks) after the request, on every clock (waiting
there only if the check is not done yet), and applies or refuses the set and replies
then: a given seed gives one flight in lockstep, and `holofc replay` flies the same.
"""

from __future__ import annotations

import json

import numpy as np

# loaded here, not by the first check on the worker: the first in-flight set's request
# tick took 21 ms with the import on the worker, 7.6 ms without (the rest is the worker
# thread's start; tools/param_set_tick.py --pace on the shared 2-CPU machine)
import holofc.control.stability  # noqa: F401
from holofc.control.mission import Mission
from holofc.core.inout import SHUTDOWN_PATH, Request
from holofc.daemon.config import check_against_params
from holofc.daemon.params_tx import BLEND_S, GainBlend, flight_check, is_live, plan, prepare
from holofc.daemon.reference import Hold, land_in_place, return_and_land
from holofc.daemon.services import CheckWorker, Services
from holofc.daemon.supervisor import State
from holofc.params import ParamError, Params
from holofc.slotstate import Slotted, get_state, set_state

__all__ = ["GroundRequests", "LANDING_PHASES", "CHECK_S"]

#: an in-flight set's verdict is taken this long after its request (50 ticks at 500
#: Hz): the check's 6-70 ms with the tilt pulse at load 7.6 (tools/param_set_tick.py
#: --pace) fit in it; a longer one makes the verdict's tick wait (one of 28 ms was seen)
CHECK_S = 0.1

LANDING_PHASES = frozenset({"return", "land", "landed", "brake", "descend", "down"})
_SHUTDOWN_EXIT_TICKS = 5           # after the exit is allowed: DISARM / STOP reach the wire
_KILL_EXIT_TICKS = 3


class GroundRequests(Slotted):
    """The requests of one core (holofc.daemon.services.Host): its own state is the
    services' counters, the request being handled and the gain blend under way."""

    __slots__ = ("core", "services", "rid", "blend", "worker", "pending", "busy",
                 "check_ticks")

    def __init__(self, core, worker: CheckWorker | None = None):
        self.core = core                      # the FlightCore these requests act on
        self.services = Services(self)
        self.rid = -1                         # the request being handled (param/save)
        self.blend: GainBlend | None = None   # an accepted in-flight set going in
        self.worker = worker or CheckWorker()   # a seam: tests may pass their own
        # an in-flight set being checked: (future, due tick, old, new, keys, prepared,
        # done); a blend under way takes no step meanwhile (the check starts from it)
        self.pending: tuple | None = None
        self.busy = False                     # blend or pending: tick() has work
        self.check_ticks = max(1, round(CHECK_S * core.cfg.daemon.rate_hz))

    # -- per tick ----------------------------------------------------------------------
    def handle(self, req: Request) -> None:
        """One request, decided now; its reply goes into the tick's CoreOutput."""
        core = self.core
        replies = core._out.replies
        rid = req.rid
        if req.path == SHUTDOWN_PATH:
            self._shutdown(req.payload)
            return

        def reply(obj, _rid=rid) -> None:
            replies.append((_rid, obj))

        self.rid = rid
        try:
            self.services.handle(req.path, req.payload, reply)
        except Exception as exc:  # a bug in a handler must not end the loop
            core.internal_errors += 1
            core.last_internal_error = f"{type(exc).__name__}: {exc}"
            reply({"ok": False, "reason": f"internal error: {type(exc).__name__}: {exc}"})

    def tick(self, t_s: float) -> None:
        """Every tick while busy: a pending check's verdict when due, else the blend's
        next step."""
        core = self.core
        if self.pending is not None:
            if core.ticks >= self.pending[1]:
                self._decide()
            return
        blend = self.blend
        assert blend is not None   # busy: a pending check, or a blend
        blend.step(t_s, core.stack)
        if blend.done:
            self.blend = None
            self.busy = False

    def _decide(self) -> None:
        """The pending set's verdict (waited for if the worker is not done: a loaded
        machine), then the set blended in, or refused; the reply goes out now."""
        assert self.pending is not None
        fut, _, old, new, keys_, prep, done = self.pending
        self.pending = None
        self.busy = self.blend is not None
        try:
            why = fut.result()
        except Exception as exc:  # a bug in the check: refused, counted
            core = self.core
            core.internal_errors += 1
            core.last_internal_error = f"{type(exc).__name__}: {exc}"
            why = f"internal error checking the set: {type(exc).__name__}: {exc}"
        if why:
            done(False, why)
            return
        self._blend_in(old, new, keys_, prep)
        done(True, "")

    # -- Services' host interface (holofc.daemon.services.Host) ---------------------------
    @property
    def params(self) -> Params:
        return self.core.params

    def state_name(self) -> str:
        return self.core.sup.state.name

    def fly_trajectory(self, text: str, finish) -> None:
        self.core.flights.fly_trajectory(text, finish)

    def fly_waits(self) -> bool:
        """A scenario's cmd/fly now waits for the pre-takeoff servo identification."""
        si = self.core.servo_ident
        return (si is not None and si.result is None and self.core.flights.job is None)

    def fly_after_ident(self, args: dict, finish) -> None:
        self.core.flights.fly_after_ident(args, finish)

    def set_params(self, changes: dict, done) -> None:
        """param/set (Services): DISARMED, decided now (apply_params); otherwise the
        set is planned now and its margins checked on the worker, done(ok, reason)
        called at the tick the verdict is taken (module doc)."""
        core = self.core
        if self.pending is not None:
            done(False, "a parameter set is being checked already; send it again")
            return
        if core.sup.state is State.DISARMED:
            done(*self.apply_params(changes))
            return
        old = self._blend_base()
        try:
            new, keys_ = plan(core.params, changes, live_only=True)
            prep = prepare(core.stack, core.params, new, keys_, rebuild=False)
        except ParamError as exc:
            done(False, str(exc))
            return
        fut = self.worker.submit(flight_check, old, new, keys_)
        self.pending = (fut, core.ticks + self.check_ticks, old, new, keys_, prep, done)
        self.busy = True

    def apply_params(self, changes: dict, *, in_flight_rules: bool = True) -> tuple[bool, str]:
        """param/set: all changes at this tick boundary, or none. Not DISARMED (armed,
        flying, landing): live keys only, the closed loop they give checked for margins
        (params_tx.flight_check), and gains and C(s) blended in over BLEND_S.
        in_flight_rules False (holofc replay's what-if: the set as if it had been in
        force): live keys only, taken at once, unchecked."""
        core = self.core
        disarmed = core.sup.state is State.DISARMED
        if not in_flight_rules and not disarmed:
            try:
                new, keys_ = plan(core.params, changes, live_only=True)
                prep = prepare(core.stack, core.params, new, keys_, rebuild=False)
            except ParamError as exc:
                return False, str(exc)
            prep.commit(core.stack, core._install_stack)
            core.params = new
            core.param_gen += 1
            return True, ""
        old = self._blend_base()
        try:
            new, keys_ = plan(core.params, changes, live_only=not disarmed)
            if disarmed:
                check_against_params(core.cfg, new)
            else:
                why = flight_check(old, new, keys_)
                if why:
                    raise ParamError(why)
            rebuild = disarmed and any(not is_live(k) for k in keys_)
            prep = prepare(core.stack, core.params, new, keys_, rebuild=rebuild)
        except ParamError as exc:
            return False, str(exc)
        if not disarmed:
            self._blend_in(old, new, keys_, prep)
            return True, ""
        prep.commit(core.stack, core._install_stack)
        self.blend = None
        self.busy = self.pending is not None
        core.params = new
        core.param_gen += 1
        core.event("param", f"generation {core.param_gen}: {', '.join(keys_)}"
                            + (" (controller rebuilt)" if rebuild else ""))
        return True, ""

    def _blend_base(self) -> Params:
        """Where a new in-flight set starts from: a blend under way where it is."""
        blend = self.blend
        if blend is not None and not blend.done:
            return blend.current(self.core.t_s)
        return self.core.params

    def _blend_in(self, old: Params, new: Params, keys_: list, prep) -> None:
        """An accepted in-flight set: the null-space cost at once (its step is the rate
        k_H, blended as a gain); gains and C(s) from old to new over BLEND_S."""
        core = self.core
        prep.gains = prep.pid = None
        prep.commit(core.stack, core._install_stack)
        self.blend = GainBlend(old, new, core.t_s)
        self.busy = True
        core.params = new
        core.param_gen += 1
        core.event("param", f"generation {core.param_gen}: {', '.join(keys_)}"
                            f" (blended in over {BLEND_S:g} s)")

    def save_path(self, requested: str | None) -> tuple[str | None, str]:
        d = self.core.cfg.daemon
        default = d.params_save or d.params
        if not default:
            return None, "no params file configured ([daemon] params or params_save)"
        if requested is None:
            return default, ""
        if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in requested):
            # a NUL made the writer raise on the worker, and no reply came (issue 24)
            return None, f"path {requested!r}: control characters (NUL, newline, ...) refused"
        if not requested.startswith("/") or not requested.endswith(".toml"):
            return None, f"path {requested!r}: must be an absolute path ending in .toml"
        allowed = default.rsplit("/", 1)[0] or "/"
        parent = requested.rsplit("/", 1)[0] or "/"
        if parent != allowed or "/../" in requested or "/./" in requested:
            return None, f"path {requested!r}: only files in {allowed} may be written"
        return requested, ""

    def save(self, params: Params, path: str) -> None:
        """param/save: the shell writes the file (I/O) and replies to the request."""
        self.core._out.saves.append((self.rid, params, path))

    def command(self, name: str, args: dict) -> tuple[bool, str]:
        core = self.core
        t_s = core.t_s
        sup = core.sup
        if name == "status":
            return True, ""
        if name == "arm":
            ok, why = sup.arm(t_s, core.health)
        elif name == "disarm":
            ok, why = sup.disarm(t_s)
        elif name == "kill":
            ok, why = sup.kill(t_s)
        elif name == "fly":
            ok, why = core.flights.cmd_fly(t_s, args)
        elif name == "land":
            ok, why = self._land(t_s)
        else:  # pragma: no cover - services checks the names
            return False, f"unknown command {name!r}"
        core.event("cmd", f"{name}: {'ok' if ok else 'refused'}{': ' + why if why else ''}")
        return ok, why

    # -- commands ------------------------------------------------------------------------
    def _land(self, t_s: float) -> tuple[bool, str]:
        core = self.core
        sup = core.sup
        if sup.state is State.FLYING and core.phase in LANDING_PHASES:
            return True, "already landing"
        ok, why = sup.land(t_s)
        if not ok or sup.state is not State.FLYING:
            return ok, why
        if core.phase == "idle":  # still on the ground: end the mission here
            core._set_plan(Mission([("landed", Hold(core.ref.p_W.copy(), np.eye(3), 1.0))]),
                           t_s)
        else:
            mc = core.cfg.mission
            core._set_plan(return_and_land(core.ref, core.hover_p_W, sup.home_z_m,
                                           return_s=mc.ramp_s, land_s=mc.land_s), t_s)
        return True, ""

    def _shutdown(self, payload: bytes | None) -> None:
        """SIGTERM / SIGINT (via the shell): land if flying, then exit; a second: kill."""
        try:
            name = json.loads(payload or b"{}").get("signal", "signal")
        except (ValueError, AttributeError):
            name = "signal"
        core = self.core
        t_s = core.t_s
        sup = core.sup
        if sup.shutting_down:
            core.event("shutdown", f"second {name}: motors stopped, exiting")
            if sup.state is not State.KILLED:
                sup.kill(t_s, f"second {name}")
            core._exit_ticks = max(core._exit_ticks, _KILL_EXIT_TICKS)
            return
        core._out.stopping = f"{name}: {'landing' if sup.action.flying else 'exiting'}"
        was_flying = sup.state is State.FLYING
        sup.request_shutdown(t_s)
        if was_flying and core.phase not in LANDING_PHASES:
            fs = core.cfg.failsafe
            ref = core.ref
            core._set_plan(land_in_place(ref.p_W, ref.v_W, ref.R_WD, sup.home_z_m,
                                         brake_s=fs.brake_s,
                                         descent_speed_m_s=fs.descent_speed_m_s,
                                         margin_m=0.0), t_s)
        core.event("shutdown", f"{name} in {sup.state.name}: "
                               + ("landing first" if sup.action.flying else "exiting"))

    # -- state (holofc.core.corestate) ---------------------------------------------------
    def __getstate__(self) -> dict:
        state = get_state(self)
        del state["core"]               # set again by the core's __setstate__
        del state["worker"]             # a thread: a new one where the state is loaded
        # a check under way replies through a closure (a log opens DISARMED, where
        # sets are decided at once: it has none)
        state["pending"] = None
        state["busy"] = self.blend is not None
        # rebuilt: the services hold a reference back; their counters are state
        s = state.pop("services")
        state["services_counts"] = (s.rejected, s.refused, s.handled)
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        counts = state.pop("services_counts")
        state.setdefault("pending", None)
        state.setdefault("busy", state.get("blend") is not None)
        state.setdefault("check_ticks", round(CHECK_S * 500))
        set_state(self, state)
        self.core = None                # the core's __setstate__ sets it
        self.worker = CheckWorker()
        self.services = Services(self)
        self.services.rejected, self.services.refused, self.services.handled = counts
