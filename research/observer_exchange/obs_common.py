"""Distributed finite-time observer: schemes 'jacobi', 'exact', 'pipe' (pipelined predictive Jacobi)."""
import numpy as np
eta, alpha = 10.0, 0.7
ga = 1.0 - alpha

def phi(x, t):
    """closed-form solution of x' = -eta sig^alpha(x) at time t from x (elementwise, t broadcast)."""
    rem = np.maximum(np.abs(x)**ga - ga*eta*t, 0.0)
    return np.sign(x) * rem**(1.0/ga)

def dec_seq(x, dt, M, L=0, hold=0):
    """mean rates over steps m=0..M of the exact decay from x: shape (M+1,)+x.shape.
    L>0: planned trajectory never faster than a linear ramp to 0 over L steps (vanishes as dt->0)."""
    ts = dt*np.maximum(np.arange(M+2) - hold, 0).reshape((-1,)+(1,)*x.ndim)   # hold: decay starts 'hold' steps later
    p = phi(x[None], ts)
    if L:
        ramp = x[None]*np.maximum(1 - np.arange(M+2).reshape((-1,)+(1,)*x.ndim)/L, 0)
        p = np.where(np.abs(ramp) > np.abs(p), ramp, p)
    return (p[1:] - p[:-1]) / dt

def settle_times(e, tt, band=0.01):
    """per agent (column of e): the last time tt its error exceeds band (0.0 if never)."""
    out = []
    for i in range(e.shape[1]):
        idx = np.nonzero(e[:, i] > band)[0]
        out.append(tt[idx.max()] if len(idx) else 0.0)
    return np.array(out)

def helix(t):
    return (np.array([5*np.sin(.2*t), 5*np.cos(.2*t), t]),
            np.array([np.cos(.2*t), -np.sin(.2*t), 1.0]),
            np.array([-.2*np.sin(.2*t), -.2*np.cos(.2*t), 0.0]))

def team_graph():
    W = np.array([[0,1,1],[1,0,1],[1,1,0]], float); b = np.array([1.,0,0]); return W, b

def run(hz, mode, W=None, b=None, P0=None, V0=None, T=3.0, leader=helix, M=10, tail='jacobi'):
    if W is None: W, b = team_graph()
    N = len(b); D = W.sum(1) + b; H = np.diag(D) - W
    dt = 1.0/hz; n = int(round(T*hz))
    x0, v0, a0 = leader(0.0)
    if P0 is None:
        P0 = np.array([x0, [0.15,-0.21,-0.18],[0.10,0.20,-0.13]]); V0 = np.array([v0, [0,0,0],[0,0,0.]])
    P = P0.copy(); V = V0.copy()
    Pr = np.zeros((N,3)); Vr = np.zeros((N,3))
    # pipeline messages: RP[m] = agent's estimate (made last step) of its rate at (last step + m)
    RP = np.zeros((M+1, N, 3)); RV = np.zeros((M+1, N, 3))
    a_prev = a0.copy()
    errs = np.zeros((n, N)); verrs = np.zeros((n, N)); rerr = np.zeros(n); vrerr = np.zeros(n)
    bb = b[:, None]
    for k in range(n):
        t = k*dt; x0, v0, a0 = leader(t)
        if k > 0:
            P = P + dt*Pr; V = V + dt*Vr
        DP = H@P - bb*x0; DV = H@V - bb*v0     # each agent: own state + predicted neighbour states
        if mode == 'jacobi':
            decP = dec_seq(DP, dt, 0)[0]; decV = dec_seq(DV, dt, 0)[0]
            Vr = (W@Vr + bb*a0 + decV)/D[:, None]
            Pr = (W@Pr + bb*v0 + decP)/D[:, None]
        elif mode == 'exact':
            decP = dec_seq(DP, dt, 0)[0]; decV = dec_seq(DV, dt, 0)[0]
            Vr = np.linalg.solve(H, bb*a0 + decV); Pr = np.linalg.solve(H, bb*v0 + decP)
        elif mode == 'pipe':
            ms = np.arange(M+1)[:, None, None]
            jerk = (a0 - a_prev)/dt if k > 0 else 0*a0
            sP = bb[None]*(v0 + ms*dt*a0)[..., :] + dec_seq(DP, dt, M)     # predicted sources s_i(k+m)
            sV = bb[None]*(a0 + ms*dt*jerk) + dec_seq(DV, dt, M)
            # neighbours' estimates for time k+m made at k-1 are their entry m+1
            nbP = np.concatenate([RP[1:], RP[-1:]], 0) if tail == 'jacobi' else np.concatenate([RP[1:], 2*RP[-1:]-RP[-2:-1]], 0)
            nbV = np.concatenate([RV[1:], RV[-1:]], 0) if tail == 'jacobi' else np.concatenate([RV[1:], 2*RV[-1:]-RV[-2:-1]], 0)
            RP = (np.einsum('ij,mjc->mic', W, nbP) + sP)/D[None, :, None]
            RV = (np.einsum('ij,mjc->mic', W, nbV) + sV)/D[None, :, None]
            Pr = RP[0]; Vr = RV[0]
        a_prev = a0
        errs[k] = np.abs(P - x0).max(1); verrs[k] = np.abs(V - v0).max(1)
        rerr[k] = np.abs(Pr - v0).max(); vrerr[k] = np.abs(Vr - a0).max()
    tt = np.arange(n)*dt
    st = lambda e: settle_times(e, tt)
    w = slice(int(1.5*hz), n)
    return dict(sp=st(errs), sv=st(verrs), rerr=rerr[w].max(), vrerr=vrerr[w].max(),
                maxerr=errs.max(), errs=errs, verrs=verrs, final=errs[-1].max())
