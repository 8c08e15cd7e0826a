"""The flight core's row of the flight log, one a tick while the log is open.

The columns are holofc.daemon.logrow.GROUPS (docs/operations.md lists them). The 49
between head and tail are one compiled call where the stack is compiled
(_native.Stack.row); row_columns is their readable form, held to it by
tests/test_native_stack.py. Plain floats: no numpy scalar per column. open_log: the
log opens (at arming), with the metadata that says what flies.
"""

from __future__ import annotations

from holofc.daemon import logrow
from holofc.model.so3 import rpy_from_rows
from holofc.params import params_to_toml

__all__ = ["open_log", "row", "row_columns"]

_PHASE_CODES = logrow.PHASE_CODES
_ZERO4 = [0.0, 0.0, 0.0, 0.0]
_NAN = float("nan")
_NAN2, _NAN4, _NAN15 = [_NAN] * 2, [_NAN] * 4, [_NAN] * 15  # no reference while not flying


def row(core, t_s: float, tick: int, missed: int) -> tuple:
    """One row in logrow.GROUPS order, as one tuple (plain floats: no numpy scalar
    per column). The shell's timing columns are its own (FlightLog). The 49 columns
    between head and tail are one compiled call where the stack is compiled
    (_native.Stack.row); row_columns is their readable form, held to it by
    tests/test_native_stack.py."""
    st = core.stack
    sup = core.sup
    act = sup.action
    est = st.estimator
    h = core.health
    dc = core.imu.decoder.counters
    ec = est.counters
    uc = core.uc
    head = (t_s, tick, sup.state, act, _PHASE_CODES.get(core.phase, -1))
    tail = (core._spin_sent, core._tilt_sent, missed, h.imu_age_s * 1e3,
            h.mocap_age_s * 1e3, dc.ok, dc.crc_errors, dc.lost, ec.accepted,
            ec.rejected + core.mocap.n_rejected, uc.frames_sent, uc.state,
            sup.failsafe_events, core.param_gen)
    c = st._c
    if c is not None:
        return c.row(head, core.ref if act.flying else None, core._cmd_alpha,
                     core._cmd_wbar, tail)
    return row_columns(core, head, tail, act.flying)


def row_columns(core, head: tuple, tail: tuple, flying: bool) -> tuple:
    st = core.stack
    est = st.estimator
    if flying:
        x = st.x
        out = st.out
        c = out.control
        ref = core.ref
        return (*head, *x.p_W.tolist(), *x.v_W.tolist(), *rpy_from_rows(x.R_WB.tolist()),
                *est.omega_B.tolist(), *ref.p_W.tolist(), *ref.v_W.tolist(),
                *rpy_from_rows(ref.R_WD.tolist()), *c.e_P_W.tolist(), *c.e_R.tolist(),
                *st.alpha_meas_rad.tolist(), *out.alpha_des_rad.tolist(),
                *core._cmd_alpha, *st.wbar_meas_rad_s.tolist(), *core._cmd_wbar, c.H,
                c.saturation, *tail)
    return (*head, *est.p_W.tolist(), *est.v_W.tolist(),
            *rpy_from_rows(est.R_WB.tolist()), *est.omega_B.tolist(), *_NAN15,
            *st.alpha_meas_rad.tolist(), *_NAN4, *core._cmd_alpha,
            *st.wbar_meas_rad_s.tolist(), *_ZERO4, *_NAN2, *tail)


def open_log(core) -> None:
    """Open the flight log (the shell does, at this tick's end) unless it is open or
    disabled; rows are produced from this tick on."""
    if not core.cfg.log.enabled or core.logging:
        return
    core.logging = True
    cfg = core.cfg
    core._out.log_open = {"vehicle": cfg.daemon.vehicle, "config": cfg.source,
                          "config_toml": cfg.source_text,
                          "params_toml": params_to_toml(core.params),
                          "param_gen": str(core.param_gen)}
