"""Study: what limits deterministic learning on `scaled`, and which parameters fix it.

Regenerates the numbers and figures of ``docs/learning_study.md``::

    python studies/learning_study.py                       # offline analysis (~5-10 min, 1 core)
    python studies/learning_study.py --quick               # skip the surrogate sweeps (~10 s)
    python studies/learning_study.py --full                # also run the two full pipelines (~3 min)
    python studies/learning_study.py --default-run runs/scaled --proposal-run runs/proposal

Sections (each prints a table; figures go to ``OUT/learning_*.png``, numbers to
``OUT/learning_study.json``, ``--out`` default ``runs/studies/learning_study``;
``--out docs/figures`` regenerates the committed figures):

A. Is Z = nu enough?  F_i is evaluated at random eta for the same nu.
B. Partial persistent excitation along the orbit: spectrum of R = (1/T) int_0^T S Sᵀ dt on the
   leader's orbit nu_d(t) (the agents' nu after the transient), vs lattice density and widths.
C. Approximation limit: least-squares fit of W to F along the orbit (the best any adaptation
   could do) and the ridge solution lambda = sigma*K2*(1 + 1/(K1*K2)) that sigma-modification
   converges to in the slow-adaptation (averaging) limit.
D. Convergence of W_hat vs Gamma, sigma and the window (24): a per-agent linear time-varying
   surrogate (perfect observer; S and F evaluated on nu_d(t); z-dynamics exact), RK4.
E. Full pipeline runs (default preset vs proposal): the issue's figures of merit, the
   eps -> tracking map z1 ~ eps/(K1*K2 + 1), and where the experience run's nu goes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from formlearn_sym.results.metrics import rbf_basis_numpy
from formlearn_sym.lower.plant import unknown_dynamics_function
from formlearn_sym.scenario import Lattice, Scenario, load_preset

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "runs" / "studies" / "learning_study"
#: the proposal (exact values; width = 1.0 lattice spacing per axis)
PROPOSAL = {"rbf.widths": [6.0 / 7.0, 6.0 / 7.0, 0.2 / 7.0], "gains.Gamma": 30.0,
            "gains.sigma": 1e-5}


# ----------------------------------------------------------------------------- orbit
def orbit_nu(sc: Scenario, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Leader body velocity nu_d(t) = Jᵀ(psi0) eta0_dot (what every agent's nu converges to)."""
    from scipy.linalg import expm

    A0, chi0 = np.asarray(sc.leader.A0, float), np.asarray(sc.leader.chi0, float)
    # chi0(t) = expm(A0 t) chi0: sample exactly via the eigen-decomposition of one step
    X = np.array([expm(A0 * tt) @ chi0 for tt in np.atleast_1d(t)]) if len(t) < 50 else None
    if X is None:
        dt = t[1] - t[0]
        E = expm(A0 * dt)
        X = np.empty((len(t), 6))
        X[0] = expm(A0 * t[0]) @ chi0
        for k in range(1, len(t)):
            X[k] = E @ X[k - 1]
    psi, ed = X[:, 2], X[:, 3:6]
    c, s = np.cos(psi), np.sin(psi)
    nu = np.stack([c * ed[:, 0] + s * ed[:, 1], -s * ed[:, 0] + c * ed[:, 1], ed[:, 2]], 1)
    return nu, psi


def true_F(sc: Scenario, nu: np.ndarray, eta: np.ndarray | None = None) -> np.ndarray:
    """F_i(eta, nu) of every agent at the points nu (m, 3) -> (N, m, 3)."""
    m = nu.shape[0]
    eta = np.zeros((m, 3)) if eta is None else eta
    return np.stack([np.asarray(unknown_dynamics_function(a).map(m)(eta.T, nu.T)).T
                     for a in sc.agents])


def lattice_with_ratio(base: Lattice, nodes, ratio: float) -> Lattice:
    sp = [(u - lo) / (k - 1) for lo, u, k in zip(base.lower, base.upper, nodes)]
    return Lattice(base.lower, base.upper, tuple(nodes), tuple(ratio * s for s in sp))


def width_ratio(lat: Lattice) -> float:
    sp = [(u - lo) / (k - 1) for lo, u, k in zip(lat.lower, lat.upper, lat.nodes)]
    return float(np.mean(np.asarray(lat.widths) / np.asarray(sp)))


# ----------------------------------------------------------------------------- A
def section_a(sc: Scenario, n: int = 2000) -> dict:
    rng = np.random.default_rng(0)
    nu = rng.uniform(-3, 3, (n, 3)) * np.array([1, 1, 0.1 / 3])
    F0 = true_F(sc, nu)
    F1 = true_F(sc, nu, rng.normal(0, 50, (n, 3)))
    d = float(np.abs(F0 - F1).max())
    print(f"A. max |F(eta1, nu) - F(eta2, nu)| over {n} random points, all agents: {d:.3g}"
          " -> F depends on nu only; Z = nu loses nothing")
    return {"max_F_eta_dependence": d}


# ----------------------------------------------------------------------------- B, C
def pe_analysis(lat: Lattice, nu: np.ndarray, F: np.ndarray, K1: float, K2: float,
                Gamma: float = 10.0) -> dict:
    """Spectrum of R along the orbit, modes needed for 5 % / 1 %, LS and ridge limits."""
    n = nu.shape[0]
    S_raw = rbf_basis_numpy(lat, nu)
    S = S_raw / np.sqrt(n)
    U, sv, _ = np.linalg.svd(S, full_matrices=False)
    lam = sv ** 2                                   # eigenvalues of R = (1/T) int S Sᵀ dt
    near = S_raw.max(0) > 0.1
    lam_near = np.linalg.eigvalsh((S[:, near].T @ S[:, near]))
    need = {}
    for tgt in (0.05, 0.01):
        ks = []
        for i in range(F.shape[0]):
            for ax in range(3):
                f = F[i, :, ax] / np.sqrt(n)
                c = U.T @ f
                res = np.sqrt(np.maximum(f @ f - np.cumsum(c ** 2), 0)) / np.linalg.norm(f)
                ks.append(int(np.argmax(res <= tgt)))
        k = max(ks)
        need[tgt] = (k + 1, float(lam[k]))
    kq = 1 + 1 / (K1 * K2)
    ls, ridge = [], {}
    for i in range(F.shape[0]):
        fit = U @ (U.T @ F[i])                     # least squares = projection on range(S)
        ls.append(np.sqrt(((F[i] - fit) ** 2).mean(0)) / np.sqrt((F[i] ** 2).mean(0)))
    for sig in (1e-6, 1e-5, 1e-4, 1e-3):
        worst = []
        shrink = lam / (lam + sig * K2 * kq)       # ridge fit on the orbit, via the SVD of S
        for i in range(F.shape[0]):
            fit = U @ (shrink[:, None] * (U.T @ F[i]))
            worst.append(np.sqrt(((F[i] - fit) ** 2).mean(0)) / np.sqrt((F[i] ** 2).mean(0)))
        ridge[sig] = float(np.max(worst))
    return {
        "nodes": list(lat.nodes), "widths": list(lat.widths), "width_ratio": width_ratio(lat),
        "n_neurons": lat.size, "n_near": int(near.sum()), "lam": lam[:40].tolist(),
        "lam_max": float(lam[0]), "lam_min_near": float(lam_near[0]),
        "n_lam_gt_1e-3": int((lam > 1e-3).sum()),
        "modes_5pct": need[0.05][0], "lam_5pct": need[0.05][1],
        "modes_1pct": need[0.01][0], "lam_1pct": need[0.01][1],
        "tau_1pct_s": K2 * kq / (Gamma * need[0.01][1]),
        "fast_rate": Gamma * float(lam[0]) / (K2 * kq),
        "ls_rel_max": float(np.max(ls)), "ridge_rel_max": ridge,
    }


def section_bc(sc: Scenario, figdir: Path) -> dict:
    T = sc.leader.period
    t = np.arange(2000) * T / 2000
    nu, _ = orbit_nu(sc, t)
    F = true_F(sc, nu)
    K1, K2 = sc.gains.K1[0][0], sc.gains.K2[0][0]
    print(f"B. orbit nu_d: u, v on a circle of radius {np.hypot(nu[:, 0], nu[:, 1]).mean():.3f} m/s, "
          f"r in [{nu[:, 2].min():.3f}, {nu[:, 2].max():.3f}] rad/s; "
          f"RMS F per axis (agent 1) {np.sqrt((F[0] ** 2).mean(0)).round(2).tolist()}")
    rows = []
    for nodes in ((6, 6, 6), (8, 8, 8), (10, 10, 10), (12, 12, 8)):
        for ratio in (1.0, 1.5, 2.1, 3.0):
            rows.append(pe_analysis(lattice_with_ratio(sc.lattice, nodes, ratio), nu, F, K1, K2))
    hdr = (f"{'nodes':>12s} {'w/h':>4s} {'near':>5s} {'lam_max':>8s} {'lam_min_near':>12s} "
           f"{'#>1e-3':>6s} {'lam(5%)':>9s} {'lam(1%)':>9s} {'tau1%(G10)':>10s} "
           f"{'LS':>7s} {'ridge s=1e-4':>12s} {'1e-5':>7s}")
    print("B/C. PE spectrum and approximation limits along the orbit (worst agent and axis)")
    print(hdr)
    for r in rows:
        print(f"{str(tuple(r['nodes'])):>12s} {r['width_ratio']:4.1f} {r['n_near']:5d} "
              f"{r['lam_max']:8.3g} {r['lam_min_near']:12.2e} {r['n_lam_gt_1e-3']:6d} "
              f"{r['lam_5pct']:9.2e} {r['lam_1pct']:9.2e} {r['tau_1pct_s']:10.3g} "
              f"{100 * r['ls_rel_max']:6.3f}% {100 * r['ridge_rel_max'][1e-4]:11.2f}% "
              f"{100 * r['ridge_rel_max'][1e-5]:6.2f}%")
    _plot_pe(rows, figdir / "learning_pe.png")
    return {"orbit_F_rms_agent1": np.sqrt((F[0] ** 2).mean(0)).tolist(),
            "lattices": [{**r, "ridge_rel_max": {str(k): v for k, v in r["ridge_rel_max"].items()}}
                         for r in rows]}


def _plot_pe(rows, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for r in rows:
        if tuple(r["nodes"]) == (8, 8, 8):
            ax[0].semilogy(np.arange(1, len(r["lam"]) + 1), r["lam"], "o-", ms=3,
                           label=f"8x8x8, width {r['width_ratio']:.1f} spacings")
    ax[0].axhline(1e-4 * 50 * 1.04, color="k", ls=":", label="σK2(1+1/K1K2), σ=1e-4")
    ax[0].axhline(1e-5 * 50 * 1.04, color="gray", ls=":", label="same, σ=1e-5")
    ax[0].set_ylim(1e-9, 50)
    ax[0].set_xlabel("mode index")
    ax[0].set_ylabel("eigenvalue of (1/T)∫S Sᵀ dt")
    ax[0].set_title("PE spectrum along the orbit")
    ax[0].legend(fontsize=7)
    for nodes, mk in (((6, 6, 6), "s"), ((8, 8, 8), "o"), ((10, 10, 10), "^"), ((12, 12, 8), "d")):
        rr = [r for r in rows if tuple(r["nodes"]) == nodes]
        ax[1].semilogy([r["width_ratio"] for r in rr], [r["tau_1pct_s"] for r in rr], mk + "-",
                       label=str(nodes))
        ax[2].semilogy([r["width_ratio"] for r in rr], [r["lam_max"] / r["lam_1pct"] for r in rr],
                       mk + "-", label=str(nodes))
    ax[1].axhline(1000, color="k", ls=":", label="learning_s = 1000 s")
    ax[1].set_xlabel("Gaussian width / lattice spacing")
    ax[1].set_ylabel("time constant of the slowest mode needed for 1 % (s), Γ=10")
    ax[1].set_title("convergence time needed for 1 %")
    ax[1].legend(fontsize=7)
    ax[2].set_xlabel("Gaussian width / lattice spacing")
    ax[2].set_ylabel("λ_max / λ(1 %)")
    ax[2].set_title("conditioning of the needed subspace")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- D
def surrogate(sc: Scenario, Gammas, sigmas, T_learn: float, n_per: int = 2000) -> dict:
    """Per-agent LTV surrogate of (11)(16)(17) along nu_d(t), batched over (Gamma, sigma).

    M z2' = -Jᵀ z1 - K2 z2 + W_hatᵀ S(nu_d) - F(nu_d),  z1' = -K1 z1 + J z2,
    W_hat' = -Gamma (S z2ᵀ + sigma W_hat),  from z = 0, W_hat = 0 (no initial transient).
    Neurons with S < 1e-12 on the whole orbit only leak; they are left out.
    Returns the period-mean weights (P, C, N, nn, 3) and the per-period evaluation grid.
    """
    T = sc.leader.period
    dt = T / n_per
    lat = sc.lattice
    th = np.arange(2 * n_per) * dt / 2
    nud, psi = orbit_nu(sc, th)
    S_full = rbf_basis_numpy(lat, nud)
    act = S_full.max(0) > 1e-12
    S = S_full[:, act]
    F = true_F(sc, nud)
    N = sc.n_agents
    Minv = np.stack([np.linalg.inv(a.hydro.mass_matrix()) for a in sc.agents])
    K1, K2 = sc.gains.K1[0][0], sc.gains.K2[0][0]
    G = np.asarray(Gammas, float)[:, None, None, None]
    sg = np.asarray(sigmas, float)[:, None, None, None]
    C, na = len(Gammas), int(act.sum())
    W = np.zeros((C, N, na, 3))
    z1 = np.zeros((C, N, 3))
    z2 = np.zeros((C, N, 3))
    cs, sn = np.cos(psi), np.sin(psi)
    Js = np.array([[[cs[k], -sn[k], 0], [sn[k], cs[k], 0], [0, 0, 1]] for k in range(len(th))])

    def f(k, W, z1, z2):
        Sk, Jk = S[k], Js[k]
        e = np.einsum("cnjk,j->cnk", W, Sk) - F[None, :, k, :]
        dz2 = np.einsum("nkl,cnl->cnk", Minv, -z1 @ Jk - K2 * z2 + e)
        dz1 = -K1 * z1 + z2 @ Jk.T
        dW = -G * (Sk[None, None, :, None] * z2[:, :, None, :] + sg * W)
        return dW, dz1, dz2

    nsteps = int(round(T_learn / dt))
    Pm, acc, cnt = [], np.zeros_like(W), 0
    for n in range(nsteps):
        k = (2 * n) % (2 * n_per)
        k2, k3 = (k + 1) % (2 * n_per), (k + 2) % (2 * n_per)
        a1 = f(k, W, z1, z2)
        a2 = f(k2, W + dt / 2 * a1[0], z1 + dt / 2 * a1[1], z2 + dt / 2 * a1[2])
        a3 = f(k2, W + dt / 2 * a2[0], z1 + dt / 2 * a2[1], z2 + dt / 2 * a2[2])
        a4 = f(k3, W + dt * a3[0], z1 + dt * a3[1], z2 + dt * a3[2])
        W = W + dt / 6 * (a1[0] + 2 * a2[0] + 2 * a3[0] + a4[0])
        z1 = z1 + dt / 6 * (a1[1] + 2 * a2[1] + 2 * a3[1] + a4[1])
        z2 = z2 + dt / 6 * (a1[2] + 2 * a2[2] + 2 * a3[2] + a4[2])
        acc += W
        cnt += 1
        if cnt == n_per:
            Pm.append(acc / cnt)
            acc, cnt = np.zeros_like(W), 0
    return {"Pm": np.array(Pm), "S": S[::2], "F": F[:, ::2], "T": T}


def _rel(S, F, W):
    err = np.einsum("tj,cnjk->cntk", S, W) - F[None]
    return np.sqrt((err ** 2).mean(2)) / np.sqrt((F ** 2).mean(1))[None]


def section_d(sc: Scenario, figdir: Path, T_learn: float = 1200.0) -> dict:
    prop = sc.with_updates({"rbf.widths": PROPOSAL["rbf.widths"]})
    cases = [("default lattice (w = 2.1 h)", sc, [(10, 1e-4), (50, 1e-4), (10, 1e-5)]),
             ("proposal lattice (w = 1.0 h)", prop, [(10, 1e-5), (30, 1e-5), (100, 1e-5),
                                                     (30, 1e-4), (100, 1e-6)])]
    out, curves = {}, []
    print(f"D. LTV surrogate, {T_learn:g} s: worst (agent, axis) relative RMS of the 2-period mean "
          "W_bar along the orbit; drift = period-mean change")
    for label, s, cfg in cases:
        t0 = time.perf_counter()
        r = surrogate(s, [c[0] for c in cfg], [c[1] for c in cfg], T_learn)
        Pm, S, F, T = r["Pm"], r["S"], r["F"], r["T"]
        P = Pm.shape[0]
        tt, errs, drifts = [], [], []
        for p in range(1, P):
            R = _rel(S, F, (Pm[p] + Pm[p - 1]) / 2)
            d = (np.linalg.norm((Pm[p] - Pm[p - 1]).reshape(len(cfg), 5, -1), axis=2)
                 / np.linalg.norm(Pm[p].reshape(len(cfg), 5, -1), axis=2))
            tt.append((p + 1) * T)
            errs.append(R.max(axis=(1, 2)))
            drifts.append(d.max(axis=1))
        errs, drifts = np.array(errs), np.array(drifts)
        win = {}
        for nw in (1, 2, 4):
            win[nw] = _rel(S, F, Pm[P - nw:].mean(0)).max(axis=(1, 2))
        print(f"  {label}  ({time.perf_counter() - t0:.0f} s wall)")
        for j, (g, sg) in enumerate(cfg):
            at = {int(round(tt[q])): float(errs[q, j]) for q in range(len(tt)) if q % 4 == 2}
            print(f"    Gamma={g:<4g} sigma={sg:<6g} fast rate Γλmax/K2' = "
                  f"{g * pe_fast(s) / (50 * 1.04):5.2f} rad/s (ω = 0.1): err "
                  + " ".join(f"{k}s:{100 * v:5.1f}%" for k, v in at.items())
                  + f" | end drift {100 * drifts[-1, j]:.2f}% | window 1/2/4 periods: "
                  + "/".join(f"{100 * win[nw][j]:.2f}" for nw in (1, 2, 4)) + " %")
            key = f"{label}: Gamma={g:g}, sigma={sg:g}"
            out[key] = {"t": tt, "err_max": errs[:, j].tolist(), "drift_max": drifts[:, j].tolist(),
                        "window_err": {str(nw): float(win[nw][j]) for nw in win}}
            curves.append((key, np.array(tt), errs[:, j], drifts[:, j]))
    _plot_convergence(curves, figdir / "learning_convergence.png")
    return out


def pe_fast(sc: Scenario) -> float:
    T = sc.leader.period
    nu, _ = orbit_nu(sc, np.arange(2000) * T / 2000)
    S = rbf_basis_numpy(sc.lattice, nu)
    return float(np.linalg.eigvalsh(S.T @ S / len(nu))[-1])


def _plot_convergence(curves, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(13, 4.5))
    for key, t, e, d in curves:
        ls = "--" if key.startswith("default") else "-"
        ax[0].semilogy(t, 100 * e, ls, label=key)
        ax[1].semilogy(t, 100 * d, ls, label=key)
    ax[0].axhline(5, color="k", ls=":")
    ax[0].set_xlabel("learning time (s)")
    ax[0].set_ylabel("worst rel. RMS of W̄ᵀS − F on the orbit (%)")
    ax[0].set_title("surrogate: error of the 2-period mean (24)")
    ax[1].set_xlabel("learning time (s)")
    ax[1].set_ylabel("worst period-mean weight drift (%)")
    ax[1].set_title("surrogate: weight drift per period")
    ax[0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ----------------------------------------------------------------------------- E
def run_full(sc: Scenario, out_dir: Path) -> None:
    from formlearn_sym.run.pipeline import run_pipeline

    run_pipeline(sc, out_dir, progress=False, figures=True, log=lambda *a: print(*a, flush=True))


def load_run(d: Path) -> tuple[dict, dict] | None:
    if not (d / "summary.json").exists() or not (d / "results.npz").exists():
        return None
    s = json.loads((d / "summary.json").read_text())
    with np.load(d / "results.npz") as z:
        arr = {k: z[k] for k in z.files if k.split("/")[-1] in
               ("time", "nu", "F", "WS", "z1", "z2", "eta", "chi0", "offsets")}
    return s, arr


def run_figures(name: str, s: dict, arr: dict, sc: Scenario) -> dict:
    K1, K2 = sc.gains.K1[0][0], sc.gains.K2[0][0]
    T = s["leader_period_s"]
    L, E = s["learning"], s["experience"]
    out = {"approx_rel_rms": L["approx_rel_rms"], "weight_drift": L["weight_drift"],
           "learning_rms": L["tracking_rms"], "experience_rms": E["tracking_rms"],
           "ratio": E["ratio_to_learning"], "zero_rms": s["experience_zero"]["tracking_rms"],
           "wall_s": s.get("wall_s")}
    # eps -> tracking: along the last two periods of the experience run
    t = arr["experience/time"]
    m = t >= t[-1] - 2 * T - 1e-9
    eps = arr["experience/F"][m] - arr["experience/WS"][m]
    z1 = arr["experience/z1"][m]
    out["exp_eps_rms"] = np.sqrt((eps ** 2).mean(0)).tolist()
    out["exp_z1_xy_rms"] = np.sqrt((z1[:, :, :2] ** 2).sum(2).mean(0)).tolist()
    out["exp_z1_pred"] = (np.sqrt((eps[:, :, :2] ** 2).sum(2).mean(0)) / (K1 * K2 + 1)).tolist()
    # where the experience run's nu goes: distance to the learning orbit in widths
    tl = arr["learning/time"]
    ml = tl >= tl[-1] - 2 * T - 1e-9
    w = np.asarray(sc.lattice.widths)
    nu_l, nu_e = arr["learning/nu"][ml], arr["experience/nu"]
    dist_last, dist_max = [], []
    for i in range(nu_e.shape[1]):
        d = np.min(np.linalg.norm((nu_e[:, i, None, :] - nu_l[None, ::5, i, :]) / w, axis=2), axis=1)
        dist_last.append(float(d[m].max()))
        dist_max.append(float(d.max()))
    out["exp_nu_dist_last_widths"] = dist_last
    out["exp_nu_dist_max_widths"] = dist_max
    out["exp_nu_absmax"] = np.abs(nu_e).max(axis=(0, 2)).tolist()
    e_t = np.linalg.norm((arr["experience/eta"] - arr["experience/chi0"][:, None, :3]
                          - arr["experience/offsets"][None])[:, :, :2], axis=2)
    out["exp_settle_s"] = [float(t[np.where(e_t[:, i] > 3 * E["tracking_rms"][i])[0].max()])
                           if np.any(e_t[:, i] > 3 * E["tracking_rms"][i]) else 0.0
                           for i in range(e_t.shape[1])]
    print(f"E. {name}: W_bar S vs F rel RMS per axis (%): "
          f"{(100 * np.array(out['approx_rel_rms'])).round(2).tolist()}")
    print(f"   drift {np.round(100 * np.array(out['weight_drift']), 2).tolist()} %; learning RMS "
          f"{np.round(out['learning_rms'], 4).tolist()} m; experience RMS "
          f"{np.round(out['experience_rms'], 4).tolist()} m; ratio {np.round(out['ratio'], 2).tolist()}; "
          f"W_bar=0 {np.round(out['zero_rms'], 2).tolist()} m; wall {out['wall_s']}")
    print(f"   experience eps RMS per axis (N) {np.round(out['exp_eps_rms'], 2).tolist()}")
    print(f"   experience |z1_xy| RMS {np.round(out['exp_z1_xy_rms'], 4).tolist()} m vs "
          f"|eps_xy|/(K1 K2 + 1) {np.round(out['exp_z1_pred'], 4).tolist()} m")
    print(f"   experience nu: max |nu| {np.round(out['exp_nu_absmax'], 1).tolist()}, max distance to the "
          f"learning orbit (in widths) whole run {np.round(dist_max, 1).tolist()}, last two periods "
          f"{np.round(dist_last, 3).tolist()}; |e| < 3 RMS after t = "
          f"{np.round(out['exp_settle_s'], 0).tolist()} s")
    return out


def _plot_runs(runs: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    agents = np.arange(1, 6)
    wbar = 0.38
    for j, (name, r) in enumerate(runs.items()):
        off = (j - 0.5) * wbar
        ax[0].bar(agents + off, 100 * np.max(r["approx_rel_rms"], axis=1), wbar, label=name)
        ax[1].bar(agents + off, r["experience_rms"], wbar, label=f"{name}: experience (27)")
        ax[1].plot(agents + off, r["learning_rms"], "k_", ms=14, mew=2)
        ax[2].bar(agents + off, r["ratio"], wbar, label=name)
    ax[0].axhline(5, color="k", ls=":")
    ax[0].set_title("W̄ᵀS vs F, worst axis (%), last 2 learning periods")
    ax[1].set_yscale("log")
    ax[1].set_title("tracking RMS (m): bars experience, black ticks learning")
    ax[2].axhline(2, color="k", ls=":")
    ax[2].set_yscale("log")
    ax[2].set_title("experience / learning tracking RMS")
    for a in ax:
        a.set_xlabel("agent")
        a.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _plot_orbit(name_arr: dict, sc_by_name: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, len(name_arr), figsize=(6.5 * len(name_arr), 5), squeeze=False)
    for a, (name, arr) in zip(ax[0], name_arr.items()):
        sc = sc_by_name[name]
        ctr = sc.lattice.centres()
        a.plot(ctr[:, 0], ctr[:, 1], "+", color="0.7", ms=5, label="lattice centres (u, v)")
        nu_l, nu_e = arr["learning/nu"], arr["experience/nu"]
        te = arr["experience/time"]
        a.plot(nu_e[:, 1, 0], nu_e[:, 1, 1], "-", color="tab:orange", lw=0.6,
               label="experience (27), agent 2, whole run")
        a.plot(nu_l[-1300:, 1, 0], nu_l[-1300:, 1, 1], "-", color="tab:blue", lw=2,
               label="learning orbit, agent 2, last 2 periods")
        th = np.linspace(0, 2 * np.pi, 100)
        g = sc.lattice.widths[0]
        a.plot(ctr[0, 0] + g * np.cos(th), ctr[0, 1] + g * np.sin(th), "k:", lw=0.8,
               label=f"one Gaussian's width γ = {g:.2f}")
        a.set_xlim(-3.5, 4.0)
        a.set_ylim(-3.5, 14)
        a.set_xlabel("u (m/s)")
        a.set_ylabel("v (m/s)")
        a.set_title(f"{name}: ν in the (u, v) plane")
        a.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def section_e(default_dir: Path, proposal_dir: Path, full: bool, figdir: Path) -> dict:
    sc0 = load_preset("scaled")
    sc1 = sc0.with_updates(PROPOSAL)
    if full:
        for sc, d in ((sc0, default_dir), (sc1, proposal_dir)):
            print(f"   running the full pipeline into {d} ...", flush=True)
            run_full(sc, d)
    runs, arrs, scs = {}, {}, {}
    for name, sc, d in (("default preset", sc0, default_dir), ("proposal", sc1, proposal_dir)):
        got = load_run(d)
        if got is None:
            print(f"E. {name}: no run in {d} (use --full, or pass --{name.split()[0]}-run DIR)")
            continue
        s, arr = got
        runs[name] = run_figures(name, s, arr, sc)
        arrs[name], scs[name] = arr, sc
    if runs:
        _plot_runs(runs, figdir / "learning_full_runs.png")
        _plot_orbit(arrs, scs, figdir / "learning_orbit.png")
    return runs


# ----------------------------------------------------------------------------- main
def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", "--figdir", dest="figdir", type=Path, default=DEFAULT_OUT,
                    help="folder of the figures and learning_study.json (default runs/studies/learning_study)")
    ap.add_argument("--quick", action="store_true", help="skip the surrogate sweeps (section D)")
    ap.add_argument("--full", action="store_true", help="run the default and proposal pipelines")
    ap.add_argument("--default-run", type=Path, default=ROOT / "runs" / "scaled")
    ap.add_argument("--proposal-run", type=Path, default=ROOT / "runs" / "learning_study_proposal")
    ap.add_argument("--surrogate-s", type=float, default=1200.0)
    a = ap.parse_args(argv)
    a.figdir.mkdir(parents=True, exist_ok=True)
    sc = load_preset("scaled")
    res = {"proposal": PROPOSAL}
    res["A"] = section_a(sc)
    res["BC"] = section_bc(sc, a.figdir)
    if not a.quick:
        res["D"] = section_d(sc, a.figdir, a.surrogate_s)
    res["E"] = section_e(a.default_run, a.proposal_run, a.full, a.figdir)
    (a.figdir / "learning_study.json").write_text(json.dumps(res, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
