"""Robustness: random connected follower graphs (spanning tree + extra edges), leader -> 1..3 followers."""
import sys, numpy as np
from sim2 import run, helix
from linloop import hb_params

def rand_graph(N, rng, extra):
    W = np.zeros((N, N))
    perm = rng.permutation(N)
    for a in range(1, N):                      # random spanning tree
        u = perm[a]; v = perm[rng.integers(a)]
        W[u, v] = W[v, u] = 1
    cnt = 0
    while cnt < extra:
        u, v = rng.choice(N, 2, replace=False)
        if W[u, v] == 0:
            W[u, v] = W[v, u] = 1; cnt += 1
    b = np.zeros(N); b[rng.choice(N, rng.integers(1, 4), replace=False)] = 1
    return W, b

def spec(W, b):
    D = W.sum(1) + b
    Ds = 1/np.sqrt(D); ev = np.linalg.eigvalsh(Ds[:, None]*W*Ds[None, :])   # D^-1 A is similar to this
    return ev.min(), ev.max()

if __name__ == '__main__':
    hz = float(sys.argv[1]); N = int(sys.argv[2]); trials = int(sys.argv[3]); seed = int(sys.argv[4])
    T = float(sys.argv[5]) if len(sys.argv) > 5 else 4.0
    rng = np.random.default_rng(seed)
    for tr in range(trials):
        W, b = rand_graph(N, rng, extra=max(1, N//5))
        lmin, lmax = spec(W, b)
        x0, v0, _ = helix(0.0)
        P0 = x0 + rng.uniform(-3, 3, (N, 3)); V0 = v0 + rng.uniform(-1, 1, (N, 3))
        row = []
        for lab, kw in (('exact', dict(mode='exact')), ('jacobi', dict(mode='jacobi')),
                        ('pipe20', dict(M=20)),
                        ('cheb10i', dict(M=10, spec=(-1, lmax), innov=True)),
                        ('cheb20i', dict(M=20, spec=(-1, lmax), innov=True)),
                        ('cheb10hb', dict(M=10, spec=(-1, lmax), innov=True, hb=hb_params(lmax))),
                        ('cheb20hb', dict(M=20, spec=(-1, lmax), innov=True, hb=hb_params(lmax)))):
            r = run(hz, W=W, b=b, P0=P0, V0=V0, T=T, **kw)
            sp = r['sp'].max(); sv = r['sv'].max()
            row.append('%s %.2f/%.2f %.0e' % (lab, sp if sp < T-0.2 else np.inf, sv if sv < T-0.2 else np.inf, r['rerr']))
        print('N=%d hz=%g seed=%d tr=%d nb=%d rho=%.3f lmin=%.3f |' % (N, hz, seed, tr, int(b.sum()), lmax, lmin), ' | '.join(row), flush=True)
