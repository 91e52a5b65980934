import numpy as np, time
from scipy import optimize
from piezo_control.core.metrics import benchmark_rmse
from piezo_control.core.models.mimo import simulate_periodic
from piezo_control.tools.identification.mimo_fd import frm, fd_subspace, excited_lines
import sys; sys.path.insert(0,'/tmp/fsm')
from ham_lib import play_periodic, ld, N, lines, w
R_TH=np.array([0.1,0.2,0.35,0.5,0.7,0.9])
t0=time.perf_counter()
L={}
for lv in ("100mV","300mV"):
    u,y=ld(lv,"train")
    pl=play_periodic(u[:,:,:,-1:],R_TH)[:,:,:,0,:]
    B=lines[lines*6400/N<1000]
    L[lv]=(np.fft.fft(u[:,:,:,-1],axis=0)[B],np.fft.fft(y[:,:,:,-1],axis=0)[B],np.fft.fft(pl,axis=0)[B])
def G_of(lv,W):
    U,Y,PL=L[lv]; H=U+np.einsum('kcri,ci->kcr',PL,W); HH=np.conj(np.swapaxes(H,1,2))
    return Y@HH@np.linalg.inv(H@HH)
def resid(p):
    W=p.reshape(3,-1); G1=G_of("100mV",W); G3=G_of("300mV",W)
    E=(G3-G1)/np.linalg.norm(G1,axis=(1,2))[:,None,None]
    return np.r_[E.real.ravel(),E.imag.ravel()]
p0=np.full(3*R_TH.size,0.02)
print("cost0",0.5*np.sum(resid(p0)**2))
sol=optimize.least_squares(resid,p0,bounds=(0,2),method="trf",max_nfev=80)
print("cost",sol.cost,sol.nfev,time.perf_counter()-t0)
W=sol.x.reshape(3,-1); print(np.round(W,3))
def h_of(uu):
    pp=play_periodic(uu,R_TH); return uu+np.einsum('ncrpi,ci->ncrp',pp,W)
u1,y1=ld("100mV","train"); u3,y3=ld("300mV","train")
u=np.concatenate([u1,u3],axis=2); y=np.concatenate([y1,y3],axis=2)
m=fd_subspace(frm(h_of(u),y,lines),w,28,q=38)
for lv in ("100mV","300mV"):
    ut,yt=ld(lv,"test")
    print("test",lv,"hammerstein",1e6*benchmark_rmse(yt,simulate_periodic(m,h_of(ut)))[0])
