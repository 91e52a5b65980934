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
if __name__!="__main__": raise SystemExit
t0=time.perf_counter()
u1,y1=ld("100mV","train"); u3,y3=ld("300mV","train")
u=np.concatenate([u1,u3],axis=2); y=np.concatenate([y1,y3],axis=2)
m=fd_subspace(frm(u,y,lines),w,28,q=38)
print("BLA both", time.perf_counter()-t0)
pl=play_periodic(u,R_TH); print("play", time.perf_counter()-t0)
for it in range(2):
    y0=simulate_periodic(m,u,warmup=N)
    cols=regressors(m,u,pl)
    X=np.stack([c[100:].ravel() for c in cols],axis=1); b=(y-y0)[100:].ravel()
    wts=np.linalg.lstsq(X,b,rcond=None)[0]
    print("it",it,"weights per channel", np.round(wts.reshape(3,-1),3), time.perf_counter()-t0)
    # hysteresis output h_j = u_j + sum w_ji play_i(u_j); refit the linear part on h
    h=u+np.einsum('ncrpi,ci->ncrp',pl,wts.reshape(3,-1))
    def pred(m, uu, pll):
        hh=uu+np.einsum('ncrpi,ci->ncrp',pll,wts.reshape(3,-1))
        return simulate_periodic(m,hh,warmup=N)
    for lv in ("100mV","300mV"):
        ut,yt=ld(lv,"test"); plt_=play_periodic(ut,R_TH)
        print("  test",lv,"hammerstein", 1e6*benchmark_rmse(yt,pred(m,ut,plt_))[0], "linear", 1e6*benchmark_rmse(yt,simulate_periodic(m,ut))[0])
    m=fd_subspace(frm(h,y,lines),w,28,q=38)
