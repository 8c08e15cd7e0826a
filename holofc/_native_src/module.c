/*
 * holofc._native: the simulator's and the controller's inner loops, compiled.
 *
 * Each function here computes the equations of a Python definition that stays in the
 * tree as the readable form and the fallback when this module is not built
 * (HOLOFC_NATIVE=0 selects it on purpose):
 *
 *   Body.rhs        <- holofc/model/dynamics.py  VehicleModel.accelerations   (1')-(5)
 *                      (diagonal I_B, no aero terms; J(alpha) solved by cofactors)
 *   Body.tilt_jump  <- VehicleModel.tilt_jump_domega (momentum-conserving rate jump)
 *   Body.solve_inertia <- VehicleModel.solve_inertia (an angular impulse's rate change)
 *   Body.servo_input <- holofc/sim/plant/plant.py  Plant.set_servo_input (ServoDynamics.velocity_jump,
 *                      then the tilt jump)
 *   Body.step       <- holofc/sim/plant/plant.py  Plant.step_reference / Plant.derivative (RK4,
 *                      inputs held; servo (28) with rate limit and end stops, BL-Ctrl lag)
 *   Decoupling.update <- holofc/model/decoupling.py  Decoupling.update   (14)-(15), (24)
 *   weighted_solve  <- TrackingController._solve_qr, the A^+ step of (16), (23)
 *   Law.step        <- TrackingController.step up to the solve, (16)-(20), (23)
 *                      (TrackingController._law_inputs)
 *   Smith.step      <- holofc/control/servo.py  SmithPredictor.step (with _advance,
 *                      _substeps, _sat_step and B2's Butterworth2.step_floats); Smith.reset,
 *                      .set_gains <- SmithPredictor.reset, .set_gains
 *   Stack.step      <- holofc/control/stack.py  FlightStack.step: PoseEstimator.fill, B2 on
 *                      the measured alpha (Butterworth2), Law.control's computation, (27)
 *                      (TiltIntegrator.step), Smith.step's, the spins' square roots
 *   FrameDecoder    <- holofc/protocol/framing.py  FrameDecoder, the boards' own decoder
 *                      (firmware/common/protocol.c, via _codec.c); feed_si <- links.py
 *                      ImuInput.on_bytes
 *   mocap_take      <- holofc/control/estimator.py  PoseEstimator.on_mocap, the pose taken
 *                      through the gate, with valid from the method's start (its checks,
 *                      _screen, _take, _accepted); every other case returns to the method
 *   Sensors, Boards, mocap_encode <- the emulated world's sensors, boards and mocap
 *                      publisher (holofc/sim/sensors_sim.py, emu_boards.py; _world.c's
 *                      header lists them)
 *   servo_delay_imu <- holofc/control/servo_adapt.py  ServoDelayAdapter.on_imu (four servos,
 *                      lists of floats; the rebuild's _move stays the Python method's)
 *   latency_lead    <- holofc/control/latency.py  MocapLatency.lead_velocity
 *   sup_quiet       <- holofc/daemon/supervisor.py  Supervisor.update on a quiet FLYING
 *                      tick (_flight_faults, _battery_low; every other tick: the method)
 *   Mission.sample  <- holofc/control/mission.py  Mission.sample over _Move, _Warped, AsIs
 *                      (with Trajectory.values, EightShape / FixedPoint, Sinusoid /
 *                      SmoothStep / Constant, step7, step7_integral: trajectory.py)
 *
 * Where a Python form is on floats (the Smith predictor, the law's output side) the
 * operations are done in its order, and the extension is built with -ffp-contract=off,
 * so that the results agree with it to the last bit or so; against the numpy
 * definitions they agree to rounding (1e-12 to 1e-14).  tests/test_native.py and
 * tests/test_model.py pin them together.  Change both or neither.
 *
 * Arrays are passed as objects with the buffer protocol (numpy float64 arrays,
 * C-contiguous); read-only inputs may also be sequences of floats.
 *
 * The files, named by the Python package each accelerates (model_*, control_*,
 * protocol_*, daemon_*, sim_*; the emulated world's _world.c, the flight log's
 * _flightlog.c, the daemon shell's _shell.c and the links' _codec.c beside them in
 * holofc/), and the binding layer (bind_attr.c: attribute access; bind_args.c: the
 * conversion of arguments and results; this file: the module).  They are included here
 * into one translation unit, in this order (each uses what the ones before define), so
 * that the small helpers inline across files and the statics stay private; setup.py
 * compiles this file.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include <structmember.h>

#define MAXR 8 /* propeller groups */

#include "bind_attr.c"
#include "bind_args.c"
#include "model_body.c"
#include "model_decoupling.c"
#include "bind_model.c"
#include "control_tracking.c"
#include "control_servo.c"
#include "bind_control.c"
#include "control_stack.c"
#include "control_mission.c"
#include "sim_rows.c"
#include "control_estimator.c"
#include "control_adapt.c"
#include "daemon_supervisor.c"
/* the serial links' codec: the boards' decoder (firmware/common/protocol.c) */
#include "_codec.c"
#include "protocol_mocap.c"
#include "core_health.c"
#include "daemon_links.c"
#include "_world.c"
#include "_flightlog.c"
#include "_shell.c"

/* getattr_c(o, name) / setattr_c(o, name, v): attr_get / attr_set from Python, so that
 * the tests can hold the slot path to getattr / setattr (tests/test_native.py) */
static int attr_args(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want, const char *fn)
{
    if (check_nargs(nargs, want, fn) < 0)
        return -1;
    if (!PyUnicode_Check(args[1])) {
        PyErr_Format(PyExc_TypeError, "%s: the name must be a str", fn);
        return -1;
    }
    return 0;
}

static PyObject *getattr_c(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (attr_args(args, nargs, 2, "getattr_c") < 0)
        return NULL;
    return attr_get(args[0], args[1]);
}

static PyObject *setattr_c(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (attr_args(args, nargs, 3, "setattr_c") < 0)
        return NULL;
    if (attr_set(args[0], args[1], args[2]) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef module_methods[] = {
    {"register_slots", (PyCFunction)register_slots, METH_O,
     "register_slots(cls): the compiled code reads and writes cls's __slots__ at their "
     "offsets (holofc.slotstate.SlotMeta registers every Slotted class)."},
    {"slots_changed", (PyCFunction)slots_changed, METH_NOARGS,
     "slots_changed(): a registered class changed; its slots are looked up again."},
    {"slot_offset_c", (PyCFunction)(void (*)(void))slot_offset_c, METH_FASTCALL,
     "slot_offset_c(o, name): the slot offset the compiled code uses for o.name, or -1 "
     "(getattr / setattr)."},
    {"getattr_c", (PyCFunction)(void (*)(void))getattr_c, METH_FASTCALL,
     "getattr_c(o, name): getattr as the compiled code reads attributes (slots direct)."},
    {"setattr_c", (PyCFunction)(void (*)(void))setattr_c, METH_FASTCALL,
     "setattr_c(o, name, v): setattr as the compiled code writes attributes."},
    {"codec_register", (PyCFunction)codec_register, METH_VARARGS,
     "codec_register(Frame, {TYPE: cls}, si_scales, cmd_scales): what the codec builds."},
    {"cmd_frame", (PyCFunction)(void (*)(void))cmd_frame, METH_FASTCALL,
     "cmd_frame(TYPE, values, seq) -> (frame, saturated): SPIN_CMD / TILT_CMD from SI."},
    {"weighted_solve", (PyCFunction)(void (*)(void))weighted_solve, METH_FASTCALL,
     "weighted_solve(A, S, nu_minus_b, zb, u_out) -> info: the weighted A^+ step of (16)."},
    {"mocap_decode", (PyCFunction)(void (*)(void))mocap_decode, METH_FASTCALL,
     "mocap_decode(payload, MocapPose) -> MocapPose, or None (protocol.mocap.decode "
     "says why)."},
    {"pose_rate", (PyCFunction)(void (*)(void))pose_rate, METH_FASTCALL,
     "pose_rate(rate_from_pose, t_s, R_WB_rows): RateFromPose.on_pose in one call."},
    {"mocap_encode", (PyCFunction)(void (*)(void))mocap_encode, METH_FASTCALL,
     "mocap_encode(seq, t_ns, p_W, q_WB, valid) -> payload, or None (protocol.mocap.encode "
     "says why)."},
    {"truth_errors", (PyCFunction)(void (*)(void))truth_errors, METH_FASTCALL,
     "truth_errors(y, R_WD, p_W) -> (angle, |e_P|, e_R): lockstep's truth monitor."},
    {"mocap_take", (PyCFunction)(void (*)(void))mocap_take, METH_FASTCALL,
     "mocap_take(estimator, t_s, p_W, q_WB[, valid]) -> True (taken as "
     "PoseEstimator.on_mocap takes it; with valid, the whole method: _screen, the gates, "
     "_take, _accepted) or None (nothing changed: the Python method decides)."},
    {"servo_delay_imu", (PyCFunction)(void (*)(void))servo_delay_imu, METH_FASTCALL,
     "servo_delay_imu(adapter, t_s, alpha_meas, y_d) -> ServoDelayAdapter.on_imu's result, "
     "or NotImplemented (nothing done: the Python method decides)."},
    {"latency_lead", (PyCFunction)(void (*)(void))latency_lead, METH_FASTCALL,
     "latency_lead(latency, estimator, p_ddot_W) -> None (MocapLatency.lead_velocity done) "
     "or NotImplemented (nothing done: the Python method decides)."},
    {"sup_quiet", (PyCFunction)(void (*)(void))sup_quiet, METH_FASTCALL,
     "sup_quiet(sup, t, h, FLYING, uc_armed, uc_killed) -> None (Supervisor.update done: "
     "a quiet flying tick) or NotImplemented (nothing done: the method decides)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef native_module = {
    PyModuleDef_HEAD_INIT, "holofc._native",
    "Compiled inner loops of the holofc simulator and controller (see the source's header).",
    -1, module_methods,
};

PyMODINIT_FUNC PyInit__native(void)
{
    if (PyType_Ready(&BodyType) < 0 || PyType_Ready(&DecType) < 0 ||
        PyType_Ready(&LawType) < 0 || PyType_Ready(&SmithType) < 0 ||
        PyType_Ready(&StackType) < 0 || PyType_Ready(&MissionType) < 0 ||
        PyType_Ready(&RowsType) < 0 || PyType_Ready(&SensorsType) < 0 ||
        PyType_Ready(&BoardsType) < 0)
        return NULL;
    if (ad_init_names() < 0 || sv_init_names() < 0)
        return NULL;
    if (intern_names(mocap_attr_names, mocap_str, MA_N) < 0 ||
        intern_names(ch_names, ch_str, CH_N) < 0 || intern_names(pr_names, pr_str, PR_N) < 0 ||
        intern_names(md_names, md_str, 5) < 0)
        return NULL;
    if (!row_nan && (!(row_nan = PyFloat_FromDouble(Py_NAN)) ||
                     !(row_zero = PyFloat_FromDouble(0.0)) ||
                     !(str_rp = PyUnicode_InternFromString("_p")) ||
                     !(str_rv = PyUnicode_InternFromString("_v")) ||
                     !(str_rR = PyUnicode_InternFromString("_R")) ||
                     !(str_rw = PyUnicode_InternFromString("_w")) ||
                     !(str_omega_B = PyUnicode_InternFromString("omega_B")) ||
                     !(str_t_gyro = PyUnicode_InternFromString("t_gyro_s"))))
        return NULL;
    PyObject *m = PyModule_Create(&native_module);
    if (!m)
        return NULL;
    Py_INCREF(&BodyType);
    Py_INCREF(&DecType);
    Py_INCREF(&LawType);
    Py_INCREF(&SmithType);
    Py_INCREF(&StackType);
    Py_INCREF(&MissionType);
    Py_INCREF(&RowsType);
    Py_INCREF(&SensorsType);
    Py_INCREF(&BoardsType);
    if (PyModule_AddObject(m, "Body", (PyObject *)&BodyType) < 0 ||
        PyModule_AddObject(m, "Decoupling", (PyObject *)&DecType) < 0 ||
        PyModule_AddObject(m, "Law", (PyObject *)&LawType) < 0 ||
        PyModule_AddObject(m, "Smith", (PyObject *)&SmithType) < 0 ||
        PyModule_AddObject(m, "Stack", (PyObject *)&StackType) < 0 ||
        PyModule_AddObject(m, "Mission", (PyObject *)&MissionType) < 0 ||
        PyModule_AddObject(m, "Rows", (PyObject *)&RowsType) < 0 ||
        PyModule_AddObject(m, "Sensors", (PyObject *)&SensorsType) < 0 ||
        PyModule_AddObject(m, "Boards", (PyObject *)&BoardsType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    if (codec_init_module(m) < 0 || flightlog_init_module(m) < 0 ||
        shell_init_module(m) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    PyModule_AddIntConstant(m, "MAX_ROTORS", MAXR);
    return m;
}
