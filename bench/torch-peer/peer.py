#!/usr/bin/env python3
"""PyTorch peer of bench/candle-cmp: the same A3C update steps, timed on one CPU thread.

Each case is one update step (forward, loss, backward, optimizer) of exactly the networks,
initial values, data, losses, clipping and optimizer of candle-cmp's candle version
(bench/candle-cmp/src/main.rs). The initial values and data come from the same seeded
SplitMix64 draws (re-implemented below with numpy), so the first step's loss equals
candle's (and ours, which candle-cmp starts from the same values) up to float rounding.

    (a) snake_critic64      actor 7-9-9-9-9 (ReLU6) + critic 7-64-64-1, batch 89, Adam 1e-4
    (b) snake_paper_critic  actor + the authors' critic 7-1-1-1-1 (ReLU6 everywhere), Adam
    (c) hexapod_seq128      residual trunk + LSTM-128 (TF BasicLSTMCell, Python loop over
                            128 steps) + heads on one 128-step sequence, clip 40, Nadam 1/6000
    (c) hexapod_seq128_nn_lstm   the same with torch.nn.LSTM (fused) in place of the loop
    (d) hexapod_6legs       6 legs' 128-step windows as batch dimension 6, each leg its own
                            initial state, one forward/backward, gradients summed
    (d) hexapod_6legs_nn_lstm    the same with torch.nn.LSTM

Prints one JSON line per case to stdout:
    {"case": ..., "median_us": ..., "iters": ..., "torch": "<version>", "threads": 1,
     "loss": [first three steps' losses]}
and a last line {"check": "threads", ...} with the CPU time of the measuring thread and of
every other thread of the process (from /proc/self/task/*/schedstat), so the caller can
reject a run that was not one thread.

Usage: peer.py [ITERS]   (snake: ITERS timed steps; hexapod: max(ITERS // 10, 5); warm-up
max(ceil(n / 10), 2) steps first, as candle-cmp's median_us).
"""

import json
import math
import os
import sys
import time

# Before torch starts any pool: one intra-op thread (MKL / OpenMP).
os.environ["OMP_NUM_THREADS"] = "1"
os.environ["MKL_NUM_THREADS"] = "1"

import numpy as np  # noqa: E402
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402
import torch.nn.functional as F  # noqa: E402

torch.set_num_threads(1)
torch.set_num_interop_threads(1)
FLUSH_DENORMAL = torch.set_flush_denormal(True)

B = 89
T = 128
H = 128
LEGS = 6

# ------------------------------------------------------------------ candle-cmp's data


def splitmix64(seed, n):
    """The first n outputs of ganglion_protocol::rng::SplitMix64::new(seed)."""
    with np.errstate(over="ignore"):
        k = np.arange(1, n + 1, dtype=np.uint64)
        z = np.uint64(seed) + k * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return z ^ (z >> np.uint64(31))


def data(seed, n, lo, hi):
    """candle-cmp's data(): SplitMix64::uniform(lo, hi) in f64, then rounded to f32."""
    u = (splitmix64(seed, n) >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))
    return (lo + (hi - lo) * u).astype(np.float32)


def tensor(a, shape):
    return torch.from_numpy(np.ascontiguousarray(a).reshape(shape))


def var(seed, rows, cols, scale):
    """candle-cmp's var(): a [rows, cols] kernel (y = x K + b) uniform in ±scale."""
    return tensor(data(seed, rows * cols, -scale, scale), (rows, cols))


def actions(seed, n, k):
    return torch.from_numpy((splitmix64(seed, n) % np.uint64(k)).astype(np.int64))


def labels(n):
    return tensor(np.array([[0.0, 0.5, 1.0][i % 3] for i in range(n * 2)], np.float32), (n, 2))


def linear(k):
    """nn.Linear holding kernel K [in, out] (its weight is K^T), zero bias."""
    lin = nn.Linear(k.shape[0], k.shape[1])
    with torch.no_grad():
        lin.weight.copy_(k.t())
        lin.bias.zero_()
    return lin


# ------------------------------------------------------------------ optimizer


class TfAdam:
    """TensorFlow's ApplyAdam (and with nesterov its Nadam), as candle-cmp's CAdam and ours:
    lr_t = lr sqrt(1 - b2^t) / (1 - b1^t); m = b1 m + (1 - b1) g; v = b2 v + (1 - b2) g^2;
    p -= lr_t * (nesterov ? b1 m + (1 - b1) g : m) / (sqrt(v) + eps).
    (torch.optim.Adam puts eps elsewhere and torch.optim.NAdam is a different method.)
    In-place tensor ops per parameter: torch.optim's default for-loop form on CPU."""

    def __init__(self, params, lr, nesterov):
        self.params = list(params)
        self.m = [torch.zeros_like(p) for p in self.params]
        self.v = [torch.zeros_like(p) for p in self.params]
        self.t = 0
        self.lr = lr
        self.nesterov = nesterov

    @torch.no_grad()
    def step(self):
        self.t += 1
        b1, b2, eps = 0.9, 0.999, 1e-8
        lr_t = self.lr * math.sqrt(1.0 - b2**self.t) / (1.0 - b1**self.t)
        for p, m, v in zip(self.params, self.m, self.v):
            g = p.grad
            m.mul_(b1).add_(g, alpha=1.0 - b1)
            v.mul_(b2).addcmul_(g, g, value=1.0 - b2)
            num = torch.add(g, m, alpha=b1 / (1.0 - b1)) if self.nesterov else m
            # Nadam: (b1 m + (1 - b1) g) = (1 - b1) (g + b1/(1 - b1) m).
            scale = lr_t * (1.0 - b1) if self.nesterov else lr_t
            p.addcdiv_(num, v.sqrt().add_(eps), value=-scale)

    def zero_grad(self):
        for p in self.params:
            p.grad = None


# ------------------------------------------------------------------ losses


def pg_entropy(logits, a, adv, beta):
    """sum -A log pi(a) - beta sum H (advantages constant)."""
    lp = F.log_softmax(logits, dim=1)
    pg = -(lp.gather(1, a.unsqueeze(1)) * adv).sum()
    ent = -(lp.exp() * lp).sum()
    return pg - beta * ent


# ------------------------------------------------------------------ snake (a), (b)


class Snake:
    def __init__(self, critic_sizes, paper_critic):
        sizes = [7, 9, 9, 9, 9]
        self.actor = nn.ModuleList(
            linear(var(10 + i, a, b, 0.5)) for i, (a, b) in enumerate(zip(sizes, sizes[1:]))
        )
        self.critic = nn.ModuleList(
            linear(var(20 + i, a, b, 0.3))
            for i, (a, b) in enumerate(zip(critic_sizes, critic_sizes[1:]))
        )
        self.paper = paper_critic
        self.oa = TfAdam(self.actor.parameters(), 1e-4, False)
        self.oc = TfAdam(self.critic.parameters(), 1e-4, False)
        self.x = tensor(data(1, B * 7, -1.0, 1.0), (B, 7))
        self.a = actions(4, B, 9)
        self.ret = tensor(data(2, B, -1.0, 1.0), (B, 1))

    def step(self):
        self.oa.zero_grad()
        self.oc.zero_grad()
        h = self.x
        for i, lin in enumerate(self.actor):
            h = lin(h)
            if i < 3:
                h = F.relu6(h)
        v = self.x
        n = len(self.critic)
        for i, lin in enumerate(self.critic):
            v = lin(v)
            if self.paper:
                v = F.relu6(v)
            elif i + 1 < n:
                v = F.relu(v)
        adv = (self.ret - v).detach()
        total = pg_entropy(h, self.a, adv, 0.01) + 0.5 * (self.ret - v).pow(2).sum()
        total.backward()
        self.oa.step()
        self.oc.step()
        return total.item()


# ------------------------------------------------------------------ hexapod (c), (d)


class HexNet(nn.Module):
    """Residual trunk + LSTM + heads, candle-cmp's CHex initial values.

    The LSTM is TF's BasicLSTMCell: z = [x, h] K + b, gate blocks i, g, f, o; c = s(f) c +
    s(i) tanh(g); h = s(o) tanh(c); no forget bias beyond b (candle-cmp's b starts at 0).
    fused=False: Python loop, x K_x for all rows at once, h K_h per step.
    fused=True: torch.nn.LSTM holding the same function (weights = K's gate blocks
    reordered to torch's i, f, g, o and transposed; bias_ih = b; bias_hh = 0, frozen).
    """

    def __init__(self, fused):
        super().__init__()
        self.dense = nn.ModuleList(
            linear(var(30 + i, 7 if i == 0 else H, H, math.sqrt(6.0 / ((7 if i == 0 else H) + H))))
            for i in range(6)
        )
        k = var(40, 2 * H, 4 * H, 0.1)
        self.fused = fused
        if fused:
            blk = [k[:, j * H:(j + 1) * H] for j in range(4)]  # i, g, f, o
            perm = torch.cat([blk[0], blk[2], blk[1], blk[3]], dim=1)  # i, f, g, o
            self.lstm = nn.LSTM(H, H)
            with torch.no_grad():
                self.lstm.weight_ih_l0.copy_(perm[:H].t())
                self.lstm.weight_hh_l0.copy_(perm[H:].t())
                self.lstm.bias_ih_l0.zero_()
                self.lstm.bias_hh_l0.zero_()
            self.lstm.bias_hh_l0.requires_grad_(False)
        else:
            self.k = nn.Parameter(k.clone())
            self.b = nn.Parameter(torch.zeros(4 * H))
        self.policy = linear(var(50, H, 3, 0.2))
        self.value = linear(var(51, H, 1, 0.2))
        self.aux = linear(var(52, H, 2, 0.2))

    def forward(self, x, h0, c0):
        """x: [T * nb, 7] time-major (row t * nb + b); h0, c0: [nb, H]."""
        nb = h0.shape[0]
        steps = x.shape[0] // nb
        d = self.dense
        a0 = d[0](x)
        h = F.relu(d[1](a0))
        h = F.relu(d[2](h))
        h = F.relu(d[3](h))
        r = F.relu(d[4](h) + a0)
        a5 = F.relu(d[5](r))
        if self.fused:
            out, _ = self.lstm(a5.view(steps, nb, H), (h0.unsqueeze(0), c0.unsqueeze(0)))
            hseq = out.reshape(steps * nb, H)
        else:
            zx = torch.addmm(self.b, a5, self.k[:H]).view(steps, nb, 4 * H)
            kh = self.k[H:]
            h, c = h0, c0
            hs = []
            for t in range(steps):
                z = torch.addmm(zx[t], h, kh)
                i, g, f, o = z.chunk(4, dim=1)
                c = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
                h = torch.sigmoid(o) * torch.tanh(c)
                hs.append(h)
            hseq = torch.stack(hs).view(steps * nb, H)
        return self.policy(hseq), self.value(hseq), self.aux(hseq)


class Hex:
    def __init__(self, legs, fused):
        self.net = HexNet(fused)
        self.params = [p for p in self.net.parameters() if p.requires_grad]
        self.opt = TfAdam(self.params, 1.0 / 6000.0, True)
        rows = T * legs
        if legs == 1:
            # candle-cmp's case (c): one sequence from the zero state.
            self.x = tensor(data(6, rows * 7, -1.0, 1.0), (rows, 7))
            self.a = actions(5, rows, 3)
            self.adv = tensor(data(7, rows, -1.0, 1.0), (rows, 1))
            self.ret = tensor(data(8, rows, -1.0, 1.0), (rows, 1))
            self.h0 = torch.zeros(1, H)
            self.c0 = torch.zeros(1, H)
        else:
            # case (d): six legs, time-major rows, each leg its own initial state.
            self.x = tensor(data(9, rows * 7, -1.0, 1.0), (rows, 7))
            self.a = actions(10, rows, 3)
            self.adv = tensor(data(11, rows, -1.0, 1.0), (rows, 1))
            self.ret = tensor(data(12, rows, -1.0, 1.0), (rows, 1))
            self.h0 = tensor(data(13, legs * H, -0.5, 0.5), (legs, H))
            self.c0 = tensor(data(14, legs * H, -0.5, 0.5), (legs, H))
        self.labels = labels(rows)

    def step(self):
        self.opt.zero_grad()
        logits, value, aux = self.net(self.x, self.h0, self.c0)
        lp = pg_entropy(logits, self.a, self.adv, 0.01)
        lv = (self.ret - value).pow(2).sum()
        bce = F.binary_cross_entropy_with_logits(aux, self.labels, reduction="sum")
        total = lp + 0.5 * lv + 0.5 * bce
        total.backward()
        nn.utils.clip_grad_norm_(self.params, 40.0)
        self.opt.step()
        return total.item()


# ------------------------------------------------------------------ timing


def median_us(iters, f, losses):
    """candle-cmp's median_us: max(ceil(iters / 10), 2) warm-up calls, then the median of
    iters timed calls. Appends the first three calls' losses to `losses`."""
    for _ in range(max(-(-iters // 10), 2)):
        v = f()
        if len(losses) < 3:
            losses.append(v)
    ts = []
    for _ in range(iters):
        t0 = time.perf_counter_ns()
        v = f()
        ts.append((time.perf_counter_ns() - t0) * 1e-3)
        if len(losses) < 3:
            losses.append(v)
    ts.sort()
    return ts[len(ts) // 2]


def cpu_ns():
    """(CPU time of this thread, of all the process's threads), ns (Linux /proc)."""

    def sched(path):
        try:
            with open(path) as fh:
                return int(fh.read().split()[0])
        except (OSError, ValueError, IndexError):
            return 0

    own = sched("/proc/thread-self/schedstat")
    allt = sum(sched(f"/proc/self/task/{t}/schedstat") for t in os.listdir("/proc/self/task"))
    return own, allt


def main():
    iters = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    n_hex = max(iters // 10, 5)
    cases = [
        ("snake_critic64", iters, lambda: Snake([7, 64, 64, 1], False)),
        ("snake_paper_critic", iters, lambda: Snake([7, 1, 1, 1, 1], True)),
        ("hexapod_seq128", n_hex, lambda: Hex(1, False)),
        ("hexapod_seq128_nn_lstm", n_hex, lambda: Hex(1, True)),
        ("hexapod_6legs", n_hex, lambda: Hex(LEGS, False)),
        ("hexapod_6legs_nn_lstm", n_hex, lambda: Hex(LEGS, True)),
    ]
    only = os.environ.get("PEER_CASES")
    c0 = cpu_ns()
    for name, n, make in cases:
        if only and name not in only.split(","):
            continue
        model = make()
        losses = []
        med = median_us(n, model.step, losses)
        print(
            json.dumps(
                {
                    "case": name,
                    "median_us": round(med, 1),
                    "iters": n,
                    "torch": torch.__version__,
                    "threads": torch.get_num_threads(),
                    "loss": losses,
                }
            ),
            flush=True,
        )
    c1 = cpu_ns()
    own, allt = c1[0] - c0[0], c1[1] - c0[1]
    print(
        json.dumps(
            {
                "check": "threads",
                "threads": torch.get_num_threads(),
                "interop_threads": torch.get_num_interop_threads(),
                "flush_denormal": FLUSH_DENORMAL,
                "cpu_ms_measuring_thread": round(own * 1e-6, 1),
                "cpu_ms_other_threads": round(max(allt - own, 0) * 1e-6, 1),
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
