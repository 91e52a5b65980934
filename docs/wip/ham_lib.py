import numpy as np, time
from piezo_control.core.metrics import benchmark_rmse
from piezo_control.core.models.mimo import DiscreteStateSpace, simulate_periodic
from piezo_control.core.models.prandtl_ishlinskii import play_step
from piezo_control.tools.identification.mimo_fd import frm, fd_subspace, excited_lines
D="/work/shared/data/real/cubespec_fsm_piezo_mimo/"
ld=lambda lv,p:(np.load(D+f"u_{lv}_{p}.npy"),np.load(D+f"y_{lv}_{p}.npy"))
N=8192; lines=excited_lines(N,6400.0,3000.0); w=2*np.pi*lines/N
R_TH=np.array([0.02,0.05,0.1,0.2,0.35,0.5,0.7])
def play_periodic(u, r):
    """play outputs (N, ch, R, P, nr) of a periodic input, after one period of warm-up from rest h=0."""
    Nn,ch,Rr,P=u.shape
    out=np.empty((Nn,ch,Rr,P,r.size))
    for j in range(ch):
        for m in range(Rr):
            seq=np.concatenate([u[:,j,m,0]]+[u[:,j,m,p] for p in range(P)])
            h=np.zeros((1,r.size)); hs=np.empty((seq.size,r.size))
            for k,x in enumerate(seq):
                h=play_step(np.array([x]),r,h); hs[k]=h[0]
            hs=hs[Nn:]
            for p in range(P): out[:,j,m,p,:]=hs[p*Nn:(p+1)*Nn]
    return out
def regressors(model,u,pl):
    Nn,ch,Rr,P,nr=pl.shape
    cols=[]
    for j in range(ch):
        for i in range(nr):
            x=np.zeros_like(u); x[:,j]=pl[:,j,:,:,i]
            cols.append(simulate_periodic(model,x,warmup=Nn))
    return cols
