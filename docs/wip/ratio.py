import numpy as np
from piezo_control.tools.identification.mimo_fd import frm, excited_lines
D="/work/shared/data/real/cubespec_fsm_piezo_mimo/"
ld=lambda lv,p:(np.load(D+f"u_{lv}_{p}.npy"),np.load(D+f"y_{lv}_{p}.npy"))
N=8192; lines=excited_lines(N,6400.0,3000.0); f=lines*6400/N
G1=frm(*ld("100mV","train"),lines); G3=frm(*ld("300mV","train"),lines)
# express the change as an input-side matrix: G3 = G1 M(f) -> M = G1^-1 G3
M=np.linalg.solve(G1,G3)
for band in ((1,50),(50,300),(300,1000),(1000,3000)):
    s=(f>=band[0])&(f<band[1])
    Mm=np.median(M[s].real,axis=0)+1j*np.median(M[s].imag,axis=0)
    print(band, np.round(Mm,3).tolist())
