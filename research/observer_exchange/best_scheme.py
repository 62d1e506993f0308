"""Best distributed scheme found: pipelined predictive Jacobi with Chebyshev weights along the
pipeline, innovation split, and a heavy-ball filter on the step-0 innovation ("cheb-hb").

Per agent i, per axis, per channel (c = position: source b_i v0, c = velocity: source b_i a0):

  message published at step k (read by neighbours at k+1):
      xhat_i(k), r_i(k)                 (as now; neighbour predicts xhat_i(k+1) = xhat_i(k) + dt r_i(k))
      R_i(k, m), m = 1..M               (own plan: predicted rate for step k+m)
  own memory: R_i(k-1, .), R_i(k-2, .), S_i(k-1, .), C_i(k-1), a0(k-1) if leader-fed

  at step k:
      Delta_i(k) from own state and predicted neighbour states (as now)
      S_i(k, m) = b_i [v0 + m dt a0] + dec_m(Delta_i(k)),  m = 0..M
          dec_m(x) = (phi(x,(m+1)dt) - phi(x,m dt))/dt,  phi = closed-form finite-time solution
          (m = 0 is exactly finite_time_decay_rate)
      Nb_j(m)  = R_j(k-1, m+1) for m < M,  R_j(k-1, M) for m = M          (neighbours' plans)
      Sold(m)  = S_i(k-1, m+1) for m < M,  S_i(k, M) for m = M            (own previous prediction)
      J(m)     = (sum_j a_ij Nb_j(m) + Sold(m)) / d_i
      I(m)     = (S_i(k, m) - Sold(m)) / d_i                                (innovation)
      n = min(k, M - m)   (number of sweeps already spent on target step k+m)
      n = 0:   R_i(k,m) = (sum_j a_ij Nb_j(m) + S_i(k,m)) / d_i
      n = 1:   R_i(k,m) = g(m) + I(m),              g(m) = gam J(m) + (1-gam) Nb_i(m)
      n >= 2:  R_i(k,m) = w_n (g(m) - P2(m)) + P2(m) + I(m),  P2(m) = own R_i(k-2, m+2) (clipped at M)
      C_i(k)  = w_hb I(0) + beta_hb C_i(k-1)
      r_i(k)  = R_i(k,0) - I(0) + C_i(k);     xhat_i(k+1) = xhat_i(k) + dt r_i(k)

  constants: interval [-1, lmax] for the spectrum of D^-1 A (lmax = one graph-global scalar, the
  Jacobi spectral radius; -1 is a universal lower bound): gam = 2/(1 - lmax), sig = gam (1+lmax)/2,
  w_1 = 1, w_2 = 2/(2 - sig^2), w_{n+1} = 1/(1 - sig^2 w_n / 4);
  heavy ball for mu = 1-lambda in [1-lmax, 2]: w_hb = 4/(sqrt(1-lmax)+sqrt 2)^2,
  beta_hb = ((sqrt k - 1)/(sqrt k + 1))^2, k = 2/(1-lmax).
"""
import numpy as np
from obs_common import dec_seq, helix, team_graph


def constants(lmax, M):
    lmin = -1.0
    gam = 2.0/(2.0 - lmax - lmin); sig = gam*(lmax - lmin)/2.0
    w = np.ones(M+2)
    if M >= 1:
        w[2] = 2.0/(2.0 - sig**2)
        for n in range(2, M+1):
            w[n+1] = 1.0/(1.0 - sig**2*w[n]/4.0)
    mu0, mu1 = 1 - lmax, 1 - lmin
    whb = 4/(np.sqrt(mu0) + np.sqrt(mu1))**2; kap = mu1/mu0
    bhb = ((np.sqrt(kap) - 1)/(np.sqrt(kap) + 1))**2
    return gam, w, whb, bhb


def simulate(hz, W=None, b=None, P0=None, V0=None, T=3.0, M=10, lmax=None, leader=helix):
    if W is None:
        W, b = team_graph()
    N = len(b); D = W.sum(1) + b; H = np.diag(D) - W
    if lmax is None:
        Ds = 1/np.sqrt(D); lmax = np.linalg.eigvalsh(Ds[:, None]*W*Ds[None, :]).max()
    gam, w, whb, bhb = constants(lmax, M)
    dt = 1.0/hz; n = int(round(T*hz)); bb = b[:, None]; Dm = D[None, :, None]
    x0, v0, a0 = leader(0.0)
    if P0 is None:
        P0 = np.array([x0, [0.15, -0.21, -0.18], [0.10, 0.20, -0.13]]); V0 = np.array([v0, [0, 0, 0], [0, 0, 0.]])
    X = np.stack([P0, V0]).astype(float)                 # [channel, agent, axis]
    r = np.zeros_like(X)                                 # published rates r_i(k-1)
    R1 = np.zeros((2, M+1, N, 3)); R2 = np.zeros_like(R1); S1 = None; C = np.zeros_like(X)
    ms = np.arange(M+1)[:, None, None]; a_prev = a0.copy()
    err = np.zeros((2, n, N)); rerr = np.zeros((2, n))
    for k in range(n):
        t = k*dt; x0, v0, a0 = leader(t)
        if k > 0:
            X = X + dt*r
        Dl = np.stack([H@X[0] - bb*x0, H@X[1] - bb*v0])
        jerk = (a0 - a_prev)/dt if k > 0 else 0*a0
        S = np.stack([bb[None]*(v0 + ms*dt*a0) + dec_seq(Dl[0], dt, M),
                      bb[None]*(a0 + ms*dt*jerk) + dec_seq(Dl[1], dt, M)])
        Nb = np.concatenate([R1[:, 1:], R1[:, -1:]], 1)
        Sold = S if S1 is None else np.concatenate([S1[:, 1:], S[:, -1:]], 1)
        nbsum = np.einsum('ij,pmjc->pmic', W, Nb)
        J = (nbsum + Sold)/Dm; I = (S - Sold)/Dm
        P2 = np.concatenate([R2[:, 2:], R2[:, -1:], R2[:, -1:]], 1)[:, :M+1]
        Rn = np.empty_like(J)
        for m in range(M+1):
            nn = min(k, M - m)
            if nn == 0:
                Rn[:, m] = (nbsum[:, m] + S[:, m])/Dm[0]
            else:
                g = gam*J[:, m] + (1 - gam)*Nb[:, m]
                Rn[:, m] = (g if nn == 1 else w[nn]*(g - P2[:, m]) + P2[:, m]) + I[:, m]
        C = whb*I[:, 0] + bhb*C
        r = Rn[:, 0] - I[:, 0] + C
        R2, R1, S1, a_prev = R1, Rn, S, a0
        err[0, k] = np.abs(X[0] - x0).max(1); err[1, k] = np.abs(X[1] - v0).max(1)
        rerr[0, k] = np.abs(r[0] - v0).max(); rerr[1, k] = np.abs(r[1] - a0).max()
    tt = np.arange(n)*dt
    st = lambda e: np.array([tt[np.nonzero(e[:, i] > 0.01)[0].max()] if (e[:, i] > 0.01).any() else 0.0 for i in range(N)])
    wdw = (tt >= 1.5) & (tt <= 3.0)
    return dict(sp=st(err[0]), sv=st(err[1]), rerr=rerr[0, wdw].max(), vrerr=rerr[1, wdw].max())


if __name__ == '__main__':
    import sim2
    print('scheme            Hz   settle pos (f1 f2 f3)     settle vel (f1 f2 f3)     max|r-v0|  max|rv-a0|  (t in [1.5,3])')
    for hz in (50, 100, 250, 1000):
        rows = [('jacobi (current)', sim2.run(hz, mode='jacobi')), ('exact (central.)', sim2.run(hz, mode='exact')),
                ('pipe20 (local)', sim2.run(hz, M=20)),
                ('cheb-hb M=5', simulate(hz, M=5)), ('cheb-hb M=10', simulate(hz, M=10))]
        for lab, rr in rows:
            print('%-17s %4d  %-25s %-25s %.2e   %.2e' % (lab, hz, np.round(rr['sp'], 3), np.round(rr['sv'], 3), rr['rerr'], rr['vrerr']))
    # cross-check against the research simulator
    a = simulate(100, M=10); from linloop import hb_params
    bref = sim2.run(100, M=10, spec=(-1, 0.8791528700), innov=True, hb=hb_params(0.8791528700))
    print('cross-check vs sim2:', a['sp'], bref['sp'], a['rerr'], bref['rerr'])
