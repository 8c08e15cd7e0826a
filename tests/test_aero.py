"""Fig. 5: along the eight-shape the neglected rotor aerodynamics are small."""

import numpy as np

from holofc.control.tracking import ControllerInput, TrackingController
from holofc.control.trajectory import eight_shape
from holofc.model.aero import RotorAero
from holofc.params import Params
from holofc.sim.plant.plant import Plant


def test_fig5_ratios_along_the_eight_shape():
    """||T||/||F_H|| ~ 600 and ||tau_ext||/||tau_R|| ~ 30 (Fig. 5), within a factor 2."""
    P = Params()
    traj, ctrl, plant, aero = eight_shape(), TrackingController(P), Plant(P), RotorAero(P.aero)
    ref = traj.sample(0.0)
    plant.set_state(ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, np.zeros(4),
                    np.sqrt(ctrl.w_rest) * ctrl.sigma)
    x, dt = ControllerInput(), 0.002
    rT, rQ = [], []
    m = plant.model
    for k in range(int(traj.duration_s / dt)):
        traj.sample(k * dt, ref)
        x.p_W[:], x.v_W[:], x.R_WB[:] = plant.p_W, plant.v_W, plant.R_WB
        x.omega_B[:], x.alpha_rad[:] = plant.omega_B, plant.alpha
        o = ctrl.step(dt, ref, x)
        plant.set_ideal_inputs(o.w_dot, o.w_alpha)
        plant.step(dt)
        if k % 100:
            continue
        z, dz = m.rotors.axes(plant.alpha)
        v_hub = (plant.R_WB.T @ plant.v_W)[:, None] + np.cross(plant.omega_B, m.rotors.O.T).T
        vx = np.einsum("ij,ij->j", v_hub, m.rotors.x)
        vy = np.einsum("ij,ij->j", v_hub, -dz)
        vz = np.einsum("ij,ij->j", v_hub, z)
        T = m.thrust_N(plant.wbar)
        F_H, tau_R = aero.coefficients(T, plant.wbar, np.hypot(vx, vy), vz)
        Q = m.maps.drag(plant.wbar * np.abs(plant.wbar))
        rT.append(abs(T[0]) / F_H[0])
        rQ.append(abs(Q[0]) / tau_R[0])
    assert 300 < np.median(rT) < 1200
    assert 15 < np.median(rQ) < 60


def test_aero_terms_perturb_the_ideal_run_only_slightly():
    """With (6)-(9) in the plant the ideal hover still holds: the forces are small."""
    from holofc.sim.plant.closed_loop import SimConfig, run_sim

    P = Params()
    Pa = P.replace(aero=P.aero.replace(enabled=True))
    r = run_sim(SimConfig(scenario="eight", mode="ideal", duration_s=4.0), Pa)
    assert r.summary["stable"]
    assert r.summary["position_error_m"]["max"] < 5e-3
