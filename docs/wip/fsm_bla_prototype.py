import numpy as np, time
from scipy import signal, linalg
D="/work/shared/data/real/cubespec_fsm_piezo_mimo/"
def load(lv, part):
    return np.load(D+f"u_{lv}_{part}.npy"), np.load(D+f"y_{lv}_{part}.npy")
N=8192; fs=6400.0
kmax=int(np.ceil(3000/(fs/N)))
lines=np.arange(1,kmax)
def frm(u,y):
    U=np.fft.fft(u[:,:,:,-1],axis=0)[lines]   # (K,3,M)
    Y=np.fft.fft(y[:,:,:,-1],axis=0)[lines]
    G=np.empty((lines.size,3,3),complex)
    for i in range(lines.size):
        Ui, Yi = U[i], Y[i]
        G[i]=Yi@Ui.conj().T@np.linalg.inv(Ui@Ui.conj().T)
    return G
def fd_subspace(G, w, n, q=None):
    K,ny,nu=G.shape; q=q or n+1
    z=np.exp(1j*w)
    Gq=np.zeros((q*ny,K*nu),complex); Wq=np.zeros((q*nu,K*nu),complex)
    for k in range(K):
        for i in range(q):
            Gq[i*ny:(i+1)*ny,k*nu:(k+1)*nu]=z[k]**i*G[k]
            Wq[i*nu:(i+1)*nu,k*nu:(k+1)*nu]=z[k]**i*np.eye(nu)
    M=np.vstack([np.hstack([Wq.real,Wq.imag]),np.hstack([Gq.real,Gq.imag])])
    R=linalg.qr(M.T,mode='r')[0].T
    R22=R[q*nu:,q*nu:]
    Us,s,_=np.linalg.svd(R22,full_matrices=False)
    O=Us[:,:n]
    C=O[:ny]; A=np.linalg.lstsq(O[:-ny],O[ny:],rcond=None)[0]
    # B, D by least squares
    rows=[];rhs=[]
    I=np.eye(n)
    Phi=np.array([C@np.linalg.inv(z[k]*I-A) for k in range(K)])  # (K,ny,n)
    # vec: G_k = Phi_k B + D ; unknowns B (n x nu), D (ny x nu): per input column separately
    B=np.zeros((n,nu)); Dm=np.zeros((ny,nu))
    for j in range(nu):
        Amat=np.concatenate([np.concatenate([Phi, np.broadcast_to(np.eye(ny),(K,ny,ny))],axis=2)],axis=0).reshape(K*ny,n+ny)
        b=G[:,:,j].reshape(K*ny)
        X=np.linalg.lstsq(np.vstack([Amat.real,Amat.imag]),np.r_[b.real,b.imag],rcond=None)[0]
        B[:,j]=X[:n]; Dm[:,j]=X[n:]
    return A,B,C,Dm
def simulate(A,B,C,Dm,u,warm=1000):
    # u (N,3,M,P): simulate each realisation over its periods with a periodic warm-up
    Nn,nu,Mm,P=u.shape; out=np.empty((Nn,3,Mm,P))
    for m in range(Mm):
        uu=np.concatenate([u[:,:,m,p] for p in range(P)],axis=0)
        uu=np.concatenate([u[-warm:,:,m,0],uu],axis=0)
        _,yy,_=signal.dlsim((A,B,C,Dm,1.0),uu)
        yy=yy[warm:]
        for p in range(P): out[:,:,m,p]=yy[p*Nn:(p+1)*Nn]
    return out
def bench_rmse(y,yp,n_init=100):
    e=(y-yp)[n_init:]
    r=np.sqrt(np.mean(e**2,axis=0))    # (3,M,P)
    return 1e6*float(np.mean(np.mean(r,axis=(1,2))))
w=2*np.pi*lines/N
for lv in ("100mV","300mV"):
    u,y=load(lv,"train"); ut,yt=load(lv,"test")
    t=time.perf_counter(); G=frm(u,y)
    for n in (20,28):
        A,B,C,Dm=fd_subspace(G,w,n,q=n+10)
        rho=np.max(np.abs(np.linalg.eigvals(A)))
        yp=simulate(A,B,C,Dm,ut)
        print(lv,n,"rho",round(rho,4),"test RMSE um",round(bench_rmse(yt,yp),4), round(time.perf_counter()-t,1),"s")
u,y=load("100mV","train"); G=frm(u,y); A,B,C,Dm=fd_subspace(G,w,28,q=38)
ut,yt=load("300mV","test"); print("100->300", bench_rmse(yt,simulate(A,B,C,Dm,ut)))
u1,y1=load("100mV","train"); u3,y3=load("300mV","train")
G=frm(np.concatenate([u1,u3],axis=2),np.concatenate([y1,y3],axis=2)); A,B,C,Dm=fd_subspace(G,w,28,q=38)
for lv in ("100mV","300mV"):
    ut,yt=load(lv,"test"); print("both->",lv, bench_rmse(yt,simulate(A,B,C,Dm,ut)))
