"""Small-signal closed-loop analysis of the pipelined scheme (one axis, leader forcing removed).
Around an operating point where Delta_i is planned to reach 0 in h steps, a perturbation d of Delta(k)
is planned along K(m) = (1-m/h)_+^(7/3) (linearisation of the finite-time solution), so the
predicted sources are dt*s(m) = (K(m+1)-K(m)) d. h<=1 is the deadbeat case dt*dec = -Delta."""
import numpy as np
from sim2 import cheb_omegas
SHIFT2 = False

def loop_matrix(W, b, M, h, spec=None, innov=True, cinn=1.0, shift2=False, tailw=1.0, hb=None):
    N = len(b); D = W.sum(1) + b; H = np.diag(D) - W
    if spec is not None:
        lmin, lmax = spec; gam = 2/(2-lmax-lmin); sg = gam*(lmax-lmin)/2; om = cheb_omegas(sg, M)
    else:
        gam = 1.0; om = np.ones(M+2)
    K = np.maximum(1 - np.arange(M+2)/h, 0)**(7/3)
    Kp = K[1:] - K[:-1]                                   # (M+1,)
    nst = N + 4*N*(M+1) + N
    if hb is not None: w_hb, b_hb = hb
    def step(x):
        Dl = x[:N]; R1 = x[N:N+N*(M+1)].reshape(M+1, N); R2 = x[N+N*(M+1):N+2*N*(M+1)].reshape(M+1, N)
        S1 = x[N+2*N*(M+1):N+3*N*(M+1)].reshape(M+1, N); I1 = x[N+3*N*(M+1):N+4*N*(M+1)].reshape(M+1, N); C = x[N+4*N*(M+1):]
        S = Kp[:, None]*Dl[None, :]
        nb = np.concatenate([R1[1:], R1[-1:]], 0)
        Sold = np.concatenate([S1[1:], S[-1:]], 0) if innov else S
        jo = (nb@W.T + Sold)/D; inn = (S - Sold)/D
        p2 = np.concatenate([R2[2:], R2[-1:], R2[-1:]], 0)[:M+1]
        if shift2: p2 = p2 + np.concatenate([I1[1:], 0*I1[-1:]], 0)
        Rn = np.empty_like(jo)
        for m in range(M+1):
            n = M - m
            if n == 0: Rn[m] = tailw*(nb[m]@W.T + S[m])/D + (1-tailw)*nb[m]
            else:
                g = gam*jo[m] + (1-gam)*nb[m]
                Rn[m] = (g if n == 1 else om[n]*(g - p2[m]) + p2[m]) + cinn*inn[m]
        if hb is not None:
            Cn = w_hb*inn[0] + b_hb*C          # heavy-ball innovation path (replaces cinn*inn at m=0)
            r0 = Rn[0] - cinn*inn[0] + Cn
        else:
            Cn = 0*C; r0 = Rn[0]
        Dn = Dl + H@r0
        return np.concatenate([Dn, Rn.ravel(), R1.ravel(), S.ravel(), (cinn*inn).ravel(), Cn])
    return np.array([step(e) for e in np.eye(nst)]).T

def hb_params(lmax, lmin=-1.0):
    mu0, mu1 = 1 - lmax, 1 - lmin
    w = 4/(np.sqrt(mu0) + np.sqrt(mu1))**2; k = mu1/mu0; be = ((np.sqrt(k)-1)/(np.sqrt(k)+1))**2
    return w, be

def sr(W, b, M, h, **kw):
    kw.setdefault('shift2', SHIFT2)
    return np.abs(np.linalg.eigvals(loop_matrix(W, b, M, h, **kw))).max()

if __name__ == '__main__':
    from obs_common import team_graph
    W, b = team_graph(); sp = (-0.5, 0.87915287); sy = (-0.87915287, 0.87915287)
    hs = (1, 1.5, 2, 3, 5, 8, 12, 20, 40, 80)
    print('h:', hs)
    for lab, M, kw in (('jacobi', 0, {}), ('pipe5', 5, {}), ('pipe10', 10, {}), ('pipe20', 20, {}),
                       ('symcheb10 no-innov', 10, dict(spec=sy, innov=False)),
                       ('cheb10 no-innov', 10, dict(spec=sp, innov=False)),
                       ('cheb5i', 5, dict(spec=sp)), ('cheb10i', 10, dict(spec=sp)), ('symcheb10i', 10, dict(spec=sy))):
        print('%-20s' % lab, ' '.join('%.3f' % sr(W, b, M, h, **kw) for h in hs))
