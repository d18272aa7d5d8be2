"""The Python API for one agent's blocks: plant (1), observer (3)(4), RBF (15), controller (16), law (17).

    python examples/one_agent_blocks.py

Evaluates each named casadi.Function at a point, shows α̇ of eq. (13) against its
AD cross-check, and closes the loop for AUV 3 alone with an exact leader (no
network): a few seconds of CVODES.
"""

import casadi as ca
import numpy as np

from formlearn_sym import load_preset
from formlearn_sym.lower import (
    adaptation_function,
    controller_function,
    plant_function,
    rbf_function,
    unknown_dynamics_function,
)
from formlearn_sym.upper import leader_message, observer_function

sc = load_preset("scaled")
agent = sc.agents[2]  # AUV 3
M = agent.hydro.mass_matrix()
K1, K2 = np.asarray(sc.gains.K1), np.asarray(sc.gains.K2)

plant = plant_function(agent)
F = unknown_dynamics_function(agent)
rbf = rbf_function(sc.lattice)
ctrl = controller_function(sc.lattice, constants={"M": M, "K1": K1, "K2": K2, "offset": agent.offset})
ctrl_ad = controller_function(sc.lattice, alpha_dot="ad")
obs = observer_function(sc.gains.beta1, sc.gains.beta2)
adapt = adaptation_function(sc.lattice.size)
for f in (plant, F, rbf, ctrl, obs, adapt):
    print(f)

eta, nu = np.array([5.0, 24.0, 0.1]), np.array([1.5, 0.1, 0.05])
print("F(nu) =", np.asarray(F(eta, nu)).ravel())
S = np.asarray(rbf(nu)).ravel()
print(f"S(nu): {np.count_nonzero(S > 1e-3)} of {S.size} neurons above 1e-3")

# the leader and an observer that hears it directly
A0 = np.asarray(sc.leader.A0)
chi0 = np.asarray(sc.leader.chi0)
m0 = np.asarray(ca.DM(leader_message(A0, ca.DM(chi0)))).ravel()
o = obs(chi_hat=chi0, A_hat=A0, nbr_sum=m0, deg=1.0)
print("observer at the true leader: chi_hat_dot =", np.asarray(o["chi_hat_dot"]).ravel().round(4))

W = np.zeros((sc.lattice.size, 3))
args = dict(eta=eta, nu=nu, eta_ref=chi0[:3], eta_ref_dot=np.asarray(o["chi_hat_dot"]).ravel()[:3],
            eta_ref_ddot=np.asarray(o["chi_hat_ddot"]).ravel()[:3], W=W)
out = ctrl(**args)
out_ad = ctrl_ad(**args, M=M, K1=K1, K2=K2, offset=np.asarray(agent.offset))
print("tau (16) =", np.asarray(out["tau"]).ravel().round(4))
print("alpha_dot eq. (13) - AD:", np.abs(np.asarray(out["alpha_dot"]) - np.asarray(out_ad["alpha_dot"])).max())

# one agent in closed loop with the exact leader (observer replaced by chi0 itself)
x = ca.SX.sym("x", 6 + 6 + sc.lattice.size * 3)
e_, n_, c0 = x[0:3], x[3:6], x[6:12]
Wx = ca.reshape(x[12:], sc.lattice.size, 3)
A0dm = ca.DM(A0)
c0dot = ca.mtimes(A0dm, c0)
c = ctrl(eta=e_, nu=n_, eta_ref=c0[:3], eta_ref_dot=c0dot[:3],
         eta_ref_ddot=ca.mtimes(A0dm, c0dot)[:3], W=Wx)
ed, nd = plant(e_, n_, c["tau"])
Wd = adapt(S=c["S"], z2=c["z2"], W=Wx, Gamma=sc.gains.Gamma, sigma=sc.gains.sigma)["W_dot"]
ode = ca.vertcat(ed, nd, c0dot, ca.vec(Wd))
T = 30.0
# Adams with functional iteration, as formlearn_sym.solver.engine does: no Jacobian needed
sim = ca.integrator("auv3", "cvodes", {"x": x, "ode": ode}, 0.0, [T],
                    {"reltol": 1e-8, "abstol": 1e-10, "linear_multistep_method": "adams",
                     "nonlinear_solver_iteration": "functional", "max_num_steps": 200000})
x0 = np.concatenate([agent.eta0, agent.nu0, chi0, np.zeros(sc.lattice.size * 3)])
xf = np.asarray(sim(x0=x0)["xf"]).ravel()
err = xf[0:2] - (xf[6:8] + np.asarray(agent.offset)[:2])
print(f"AUV 3 alone, {T:g} s: |e_xy| = {np.linalg.norm(err):.4f} m, |W| = {np.linalg.norm(xf[12:]):.3f}")
