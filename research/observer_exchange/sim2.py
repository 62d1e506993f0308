"""Pipelined predictive Jacobi with optional Chebyshev weights along the pipeline."""
import numpy as np
from obs_common import dec_seq, helix, settle_times, team_graph

def cheb_omegas(sig, M):
    om = np.ones(M+2)
    if M >= 1: om[2 if M+1 >= 2 else 1:] = 0  # fill below
    om[1] = 1.0
    if M+1 >= 2:
        om[2] = 2.0/(2.0 - sig**2)
        for n in range(2, M+1):
            om[n+1] = 1.0/(1.0 - sig**2*om[n]/4.0)
    return om  # om[n] used to produce iterate n (n>=1)

def run(hz, W=None, b=None, P0=None, V0=None, T=3.0, leader=helix, M=10, spec=None, tail='jacobi',
        mode='pipe', record=False, innov=False, cinn=1.0, L=0, hb=None, warm=0):
    """spec=(lmin,lmax) of D^-1 A for Chebyshev; None -> plain pipelined Jacobi."""
    if W is None: W, b = team_graph()
    N = len(b); D = W.sum(1) + b; H = np.diag(D) - W
    dt = 1.0/hz; n = int(round(T*hz))
    x0, v0, a0 = leader(0.0)
    if P0 is None:
        P0 = np.array([x0, [0.15,-0.21,-0.18],[0.10,0.20,-0.13]]); V0 = np.array([v0, [0,0,0],[0,0,0.]])
    P = P0.copy(); V = V0.copy()
    if spec is not None:
        lmin, lmax = spec; gam = 2.0/(2.0 - lmax - lmin); sg = gam*(lmax - lmin)/2.0; om = cheb_omegas(sg, M)
    else:
        gam = 1.0; om = np.ones(M+2)
    Mq = M if mode == 'pipe' else 0
    R1 = np.zeros((2, Mq+1, N, 3)); R2 = np.zeros((2, Mq+1, N, 3))  # own plans at k-1, k-2 ([0]=pos,[1]=vel)
    ms = np.arange(Mq+1)[:, None, None]
    nidx = np.minimum(np.arange(n)[:, None], Mq - np.arange(Mq+1)[None, :])  # iterate number n(k,m)
    a_prev = a0.copy(); bb = b[:, None]; Dm = D[None, :, None]
    errs = np.zeros((n, N)); verrs = np.zeros((n, N)); rerr = np.zeros(n); vrerr = np.zeros(n)
    Pr = np.zeros((N, 3)); Vr = np.zeros((N, 3)); rec = []; S1 = None; C = np.zeros((2, N, 3))
    for k in range(n):
        t = k*dt; x0, v0, a0 = leader(t)
        if k > 0:
            P = P + dt*Pr; V = V + dt*Vr
        DP = H@P - bb*x0; DV = H@V - bb*v0
        jerk = (a0 - a_prev)/dt if k > 0 else 0*a0
        if mode == 'exact':
            decP = dec_seq(DP, dt, 0, L)[0]; decV = dec_seq(DV, dt, 0, L)[0]
            Vr = np.linalg.solve(H, bb*a0 + decV); Pr = np.linalg.solve(H, bb*v0 + decP)
        else:
            S = np.stack([bb[None]*(v0 + ms*dt*a0) + dec_seq(DP, dt, Mq, L, max(warm-k, 0)),
                          bb[None]*(a0 + ms*dt*jerk) + dec_seq(DV, dt, Mq, L, max(warm-k, 0))])
            if tail == 'lin' and Mq >= 1:
                last = 2*R1[:, -1:] - R1[:, -2:-1]
            else:
                last = R1[:, -1:]
            nb = np.concatenate([R1[:, 1:], last], 1)            # neighbours' messages, re-indexed to k+m
            own_prev = nb                                        # own iterate n-1 (own entry of same message)
            own_prev2 = np.concatenate([R2[:, 2:], R2[:, -1:], R2[:, -1:]], 1)[:, :Mq+1]  # own iterate n-2
            jac = (np.einsum('ij,pmjc->pmic', W, nb) + S)/Dm
            nk = nidx[k]                                         # (Mq+1,)
            if innov and S1 is not None:
                Sold = np.concatenate([S1[:, 1:], S[:, -1:]], 1)     # last step's prediction for the same times
                jac_old = (np.einsum('ij,pmjc->pmic', W, nb) + Sold)/Dm
                inn = (S - Sold)/Dm
            else:
                jac_old = jac; inn = 0*jac
            Rn = np.empty_like(jac)
            for m in range(Mq+1):
                nn = nk[m]
                if nn == 0:
                    Rn[:, m] = jac[:, m]
                else:
                    g = gam*jac_old[:, m] + (1-gam)*own_prev[:, m]
                    if nn == 1:
                        Rn[:, m] = g + cinn*inn[:, m]
                    else:
                        Rn[:, m] = om[nn]*(g - own_prev2[:, m]) + own_prev2[:, m] + cinn*inn[:, m]
            R2 = R1; R1 = Rn; S1 = S
            r0 = Rn[:, 0]
            if hb is not None:     # heavy-ball filter on the step-0 innovation (own state only)
                C = hb[0]*inn[:, 0] + hb[1]*C
                r0 = r0 - cinn*inn[:, 0] + C
            Pr = r0[0]; Vr = r0[1]
        a_prev = a0
        errs[k] = np.abs(P - x0).max(1); verrs[k] = np.abs(V - v0).max(1)
        rerr[k] = np.abs(Pr - v0).max(); vrerr[k] = np.abs(Vr - a0).max()
        if record: rec.append((DP.copy(), Pr.copy()))
    tt = np.arange(n)*dt
    st = lambda e: settle_times(e, tt)
    w = slice(int(1.5*hz), n)
    return dict(sp=st(errs), sv=st(verrs), rerr=rerr[w].max(), vrerr=vrerr[w].max(),
                maxerr=errs.max(), final=errs[-1].max(), rec=rec)
