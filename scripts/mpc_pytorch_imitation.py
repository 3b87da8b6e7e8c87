"""mpc.pytorch's side of the imitation comparison, run in an environment that has ``mpc`` installed
(``scripts/learn_through_controller.py --mpc-python PATH`` runs it there): the same data file, cost
(C = I on τ = (x, u), c = 0), horizon, Adam steps and loss as torchbr's side; prints one JSON line
with the loss before each step and the median ms per gradient step.

``python scripts/mpc_pytorch_imitation.py DATA.pt STEPS LR``
"""

import json
import sys
import time

import torch
from mpc import mpc
from mpc.mpc import LinDx, QuadCost

torch.set_num_threads(1)
data = torch.load(sys.argv[1])
steps, lr = int(sys.argv[2]), float(sys.argv[3])
x0 = data["x0"]
N, n = x0.shape
m, T = data["B"].shape[1], 12
C = torch.eye(n + m, dtype=torch.float64).repeat(T, N, 1, 1)
c = torch.zeros(T, N, n + m, dtype=torch.float64)


def inputs(A, B):
    """The LQR inputs (T, N, m) from x0: mpc.pytorch's MPC on linear dynamics, gradients kept."""
    F = torch.cat((A, B), 1).repeat(T - 1, N, 1, 1)
    solver = mpc.MPC(
        n, m, T, lqr_iter=1, n_batch=N, backprop=True, exit_unconverged=False, detach_unconverged=False, verbose=-1
    )
    _, u, _ = solver(x0, QuadCost(C, c), LinDx(F))
    return u


with torch.no_grad():
    expert = inputs(data["A"], data["B"])
A, B = (data[k].clone().requires_grad_(True) for k in ("A0", "B0"))
opt = torch.optim.Adam([A, B], lr=lr)
losses, times = [], []
for _ in range(steps):
    start = time.perf_counter()
    opt.zero_grad()
    loss = (inputs(A, B) - expert).pow(2).mean()
    loss.backward()
    opt.step()
    times.append(time.perf_counter() - start)
    losses.append(loss.item())
print(json.dumps({"losses": losses, "ms_per_step": 1e3 * sorted(times)[len(times) // 2]}))
