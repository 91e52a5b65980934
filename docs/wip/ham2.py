import numpy as np, time
from scipy import optimize
from piezo_control.core.metrics import benchmark_rmse
from piezo_control.core.models.mimo import simulate_periodic
from piezo_control.tools.identification.mimo_fd import frm, fd_subspace, excited_lines
import sys; sys.path.insert(0,'/tmp/fsm')
from ham_lib import play_periodic, ld, N, lines, w
R_TH=np.array([0.05,0.1,0.2,0.35,0.5,0.7,0.9])
t0=time.perf_counter()
u1,y1=ld("100mV","train"); u3,y3=ld("300mV","train")
u=np.concatenate([u1,u3],axis=2); y=np.concatenate([y1,y3],axis=2)
pl=play_periodic(u[:,:,:,-1:],R_TH)[:,:,:,0,:]          # last period only (N,3,12,nr)
Y=np.fft.fft(y[:,:,:,-1],axis=0)[lines]                  # (K,3,12)
PL=np.fft.fft(pl,axis=0)[lines]                          # (K,3,12,nr)
U=np.fft.fft(u[:,:,:,-1],axis=0)[lines]
wlev=np.r_[np.full(6,1/y1.std()),np.full(6,1/y3.std())]
print("prep",time.perf_counter()-t0)
def resid(p):
    W=p.reshape(3,-1)
    H=U+np.einsum('kcri,ci->kcr',PL,W)                    # (K,3,12)
    HH=np.conj(np.swapaxes(H,1,2))
    G=Y@HH@np.linalg.inv(H@HH)
    E=(Y-G@H)*wlev[None,None,:]
    return np.r_[E.real.ravel(),E.imag.ravel()]
p0=np.zeros(3*R_TH.size)
print("cost0",0.5*np.sum(resid(p0)**2), time.perf_counter()-t0)
sol=optimize.least_squares(resid,p0,method="trf",x_scale=0.1,max_nfev=60)
print("cost",sol.cost,"nfev",sol.nfev,time.perf_counter()-t0)
W=sol.x.reshape(3,-1); print(np.round(W,3))
def h_of(uu):
    pp=play_periodic(uu,R_TH); return uu+np.einsum('ncrpi,ci->ncrp',pp,W)
h=h_of(u)
m=fd_subspace(frm(h,y,lines),w,28,q=38)
for lv in ("100mV","300mV"):
    ut,yt=ld(lv,"test")
    print("test",lv,"hammerstein",1e6*benchmark_rmse(yt,simulate_periodic(m,h_of(ut)))[0])
print(time.perf_counter()-t0)
