import sys, numpy as np
from robust import rand_graph, spec
from linloop import loop_matrix, hb_params
from obs_common import team_graph
ks=(5,10,20,40,80)
def resp(W,b,M,h,**kw):
    L=loop_matrix(W,b,M,h,**kw); N=len(b)
    out=[]; X=np.zeros((L.shape[0],N)); X[:N]=np.eye(N); k0=0
    for k in ks:
        X=np.linalg.matrix_power(L,k-k0)@X; k0=k
        out.append(np.linalg.norm(X[:N],2))   # worst-case gain Delta(0)->Delta(k)
    return out
def show(W,b,lmin,lmax,lab,hs=(1,3,10,30)):
    print(lab, 'rho=%.3f lmin=%.3f  (||Delta(k)||/||Delta(0)|| worst case, k=%s)'%(lmax,lmin,ks))
    for h in hs:
        print('  h=%g exact'%h, ' '.join('%.1e'%(((1-1/h)**(7/3) if h>1 else 0)**k) for k in ks))
        for lab2, M, kw in (('jacobi',0,{}),('cheb10i',10,dict(spec=(-1,lmax))),('cheb20i',20,dict(spec=(-1,lmax))),('cheb10i+hb',10,dict(spec=(-1,lmax),hb=hb_params(lmax))),('cheb20i+hb',20,dict(spec=(-1,lmax),hb=hb_params(lmax)))):
            print('   %-12s'%lab2, ' '.join('%.1e'%v for v in resp(W,b,M,h,**kw)), flush=True)
W,b=team_graph(); show(W,b,-0.5,0.87915287,'team')
if len(sys.argv)>1:
    N=int(sys.argv[1]); seed=int(sys.argv[2]); trs=[int(x) for x in sys.argv[3].split(',')]
    rng=np.random.default_rng(seed)
    for t in range(max(trs)+1):
        W,b=rand_graph(N,rng,extra=max(1,N//5)); lmin,lmax=spec(W,b)
        x0=rng.uniform(-3,3,(N,3)); rng.uniform(-1,1,(N,3))
        if t in trs: show(W,b,lmin,lmax,'%d %d %d'%(N,seed,t))
