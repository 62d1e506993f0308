"""The pieces the research simulators share: the closed-form finite-time decay of (14), the helix
leader, the paper's follower graph, settling times (the simulator itself is sim2.run)."""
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
