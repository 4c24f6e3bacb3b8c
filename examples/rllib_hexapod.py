#!/usr/bin/env python3
"""RLlib APPO on the hexapod's legs: one shared policy for all six legs, N env runners.

The environment is ``ganglion.envs.HexapodLegs`` (a PettingZoo ``ParallelEnv``, one agent
per leg, the paper's 7 observations and 3 actions, Eq. 18's reward), wrapped by RLlib's
``ParallelPettingZooEnv``. Every leg maps to the one policy id ``leg``, so all legs share
one network, as the paper's A3C workers share theirs. The network is the paper's per-leg
network with the names ``ganglion.policy.export`` reads (``HexNet`` below: a residual trunk
of six dense layers, an LSTM, heads ``policy``, ``value`` and ``aux``).

    python examples/rllib_hexapod.py train --terrain slope:10 --env-runners 2 --out runs/rllib
    python examples/rllib_hexapod.py export runs/rllib/checkpoint --out policy.gnw
    ganglion upload policy.gnw --bus can0

``train`` stops at the first greedy evaluation at or above ``--target`` (90 % of ``--eval-starts``
random starts stabilized, the first of ganglion's two convergence criteria) or after
``--episodes`` training episodes, whichever comes first. It writes into ``--out``:

- ``metrics.csv``: one row per RLlib iteration (training episodes so far, env steps, the
  sampled episodes' stabilized fraction and mean leg reward, the greedy evaluation when one
  ran, wall time);
- ``leg_state_dict.pt``: the kept policy's PyTorch state dict (``torch.save``): the one that
  reached the target, or else the best evaluated; and ``checkpoint/``: RLlib's own checkpoint
  of the algorithm at the end (the same weights when the run reached the target);
- ``policy.gnw``: the blob ``ganglion.policy.export`` makes of it (int8, calibrated on greedy
  roll-outs), for ``ganglion upload``, and ``summary.json`` with the figures printed at the end,
  among them the fixed-point engine checked against PyTorch's own forward pass.

By default it starts a local Ray cluster. To spread the env runners over several machines,
start a cluster and point ``--address`` at it::

    head$    ray start --head --port=6379
    worker$  ray start --address=HEAD_IP:6379      # on every other machine
    head$    python examples/rllib_hexapod.py train --address auto --env-runners 16

Every machine needs the same Python environment (``ray[rllib]``, ``torch`` and this package,
``maturin develop --release -m python/Cargo.toml``).

Departures from the paper's A3C (and from ``ganglion train hexapod``): APPO is IMPALA's
V-trace actor-critic with PPO's clipped surrogate and a target network, not A3C's n-step
advantage; the sequences RLlib trains on are ``--seq-len`` steps cut from the rollouts
instead of whole episodes; Adam stands in for Nadam; the auxiliary head is exported but not
trained (RLlib's loss has no term for the too-high / on-ground labels); the run is not
deterministic (the env runners race, as A3C's workers do).
"""

import argparse
import csv
import json
import os
import sys
import time

import numpy as np


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train", help="train with APPO, export the policy")
    t.add_argument("--terrain", default="flat", help="flat, slope:DEG, rocks (HexapodLegs)")
    t.add_argument("--preset", default="paper-hexapod")
    t.add_argument("--env-runners", type=int, default=2)
    t.add_argument("--envs-per-runner", type=int, default=1)
    t.add_argument("--episodes", type=int, default=3000, help="training episode budget")
    t.add_argument("--target", type=float, default=0.9, help="greedy success to stop at")
    t.add_argument("--eval-starts", type=int, default=20)
    t.add_argument("--eval-every", type=int, default=32,
                   help="evaluate greedily after this many more training episodes")
    t.add_argument("--width", type=int, default=128, help="trunk and LSTM width")
    t.add_argument("--seq-len", type=int, default=32, help="LSTM training sequence length")
    t.add_argument("--lr", type=float, default=3e-4)
    t.add_argument("--gamma", type=float, default=0.88, help="the paper's hexapod gamma")
    t.add_argument("--entropy", type=float, default=0.01)
    t.add_argument("--batch", type=int, default=1500, help="agent steps per learner update")
    t.add_argument("--seed", type=int, default=1)
    t.add_argument("--address", default=None, help="a Ray cluster (auto, or HOST:PORT)")
    t.add_argument("--out", default="runs/rllib-hexapod")
    e = sub.add_parser("export", help="an RLlib checkpoint or a saved state dict to a policy blob")
    e.add_argument("state_dict", metavar="CHECKPOINT_OR_STATE_DICT",
                   help="train's checkpoint/ directory, or its leg_state_dict.pt")
    e.add_argument("--out", required=True)
    e.add_argument("--preset", default="paper-hexapod")
    return p.parse_args()


# ----------------------------------------------------------------------------- the network
# Imported lazily so that `--help` works without torch and Ray.


def _hexnet_class():
    import torch.nn as nn
    import torch.nn.functional as F

    class HexNet(nn.Module):
        """The paper's per-leg network with the names ``ganglion.policy.export`` reads:
        a0 = dense.0(x); three ReLU layers; a residual ReLU(dense.4(.) + a0); ReLU(dense.5);
        an LSTM; linear heads policy (3), value (1), aux (2). Dense kernels Glorot-uniform and
        biases zero, as ganglion's trainer starts them."""

        def __init__(self, obs, actions, width):
            super().__init__()
            self.dense = nn.ModuleList(
                nn.Linear(obs if i == 0 else width, width) for i in range(6)
            )
            self.lstm = nn.LSTM(width, width, batch_first=True)
            self.policy = nn.Linear(width, actions)
            self.value = nn.Linear(width, 1)
            self.aux = nn.Linear(width, 2)
            for lin in [*self.dense, self.policy, self.value, self.aux]:
                nn.init.xavier_uniform_(lin.weight)
                nn.init.zeros_(lin.bias)

        def forward(self, x, h, c):
            """x: [B, T, obs]; h, c: [B, width]. Returns the LSTM outputs [B, T, width]
            and the last h, c."""
            d = self.dense
            a0 = d[0](x)
            t = F.relu(d[1](a0))
            t = F.relu(d[2](t))
            t = F.relu(d[3](t))
            r = F.relu(d[4](t) + a0)
            a5 = F.relu(d[5](r))
            out, (h, c) = self.lstm(a5, (h.unsqueeze(0).contiguous(), c.unsqueeze(0).contiguous()))
            return out, h.squeeze(0), c.squeeze(0)

    return HexNet


def _module_class():
    from ray.rllib.core.columns import Columns
    from ray.rllib.core.learner.utils import make_target_network
    from ray.rllib.core.rl_module.apis import (
        TARGET_NETWORK_ACTION_DIST_INPUTS,
        InferenceOnlyAPI,
        TargetNetworkAPI,
    )
    from ray.rllib.core.rl_module.apis.value_function_api import ValueFunctionAPI
    from ray.rllib.core.rl_module.torch import TorchRLModule

    HexNet = _hexnet_class()

    class HexLegModule(TorchRLModule, ValueFunctionAPI, TargetNetworkAPI, InferenceOnlyAPI):
        """One leg's policy for RLlib: ``HexNet`` as ``self.net`` (so its state dict, the
        ``net.`` prefix stripped, is what ``ganglion.policy.export`` reads), its recurrent
        state as ``h`` and ``c``, and APPO's target network as ``_old_net``."""

        def setup(self):
            self.width = int(self.model_config.get("width", 128))
            self.net = HexNet(self.observation_space.shape[0], self.action_space.n, self.width)

        def get_initial_state(self):
            z = np.zeros(self.width, np.float32)
            return {"h": z, "c": z.copy()}

        def _embed(self, net, batch):
            s = batch[Columns.STATE_IN]
            out, h, c = net(batch[Columns.OBS], s["h"], s["c"])
            return out, {"h": h, "c": c}

        def _forward(self, batch, **kwargs):
            out, state = self._embed(self.net, batch)
            return {Columns.ACTION_DIST_INPUTS: self.net.policy(out), Columns.STATE_OUT: state}

        def _forward_train(self, batch, **kwargs):
            out, state = self._embed(self.net, batch)
            return {
                Columns.ACTION_DIST_INPUTS: self.net.policy(out),
                Columns.STATE_OUT: state,
                Columns.EMBEDDINGS: out,
            }

        def compute_values(self, batch, embeddings=None):
            if embeddings is None:
                embeddings, _ = self._embed(self.net, batch)
            return self.net.value(embeddings).squeeze(-1)

        def make_target_networks(self):
            self._old_net = make_target_network(self.net)

        def get_target_network_pairs(self):
            return [(self.net, self._old_net)]

        def forward_target(self, batch, **kwargs):
            out, _ = self._embed(self._old_net, batch)
            return {TARGET_NETWORK_ACTION_DIST_INPUTS: self._old_net.policy(out)}

        def get_non_inference_attributes(self):
            return ["_old_net"]

    return HexLegModule


def _callbacks_class():
    from ray.rllib.callbacks.callbacks import RLlibCallback

    class Stabilized(RLlibCallback):
        """Logs whether each training episode ended stabilized (terminated, not truncated)."""

        def on_episode_end(self, *, episode, metrics_logger=None, **kwargs):
            if metrics_logger is not None:
                metrics_logger.log_value(
                    "stabilized", float(episode.is_terminated), reduce="mean", window=100
                )

    return Stabilized


# ------------------------------------------------------------------------------ evaluation


def _net_state(algo):
    """The learner's current ``HexNet`` tensors of the ``leg`` module, ``net.`` stripped
    (the learner's, not an env runner's copy, which lags it)."""
    import torch

    sd = algo.learner_group.get_weights(module_ids=["leg"])["leg"]
    return {k[len("net."):]: torch.as_tensor(np.asarray(v)).clone()
            for k, v in sd.items() if k.startswith("net.")}


def greedy_success(net, settings, starts, seed0=10_000):
    """The fraction of ``starts`` seeded episodes (seeds ``seed0 + i``) that the greedy
    policy of ``net`` stabilizes, each leg with its own LSTM state from zero."""
    import torch

    from ganglion.envs import HexapodLegs

    env = HexapodLegs(**settings)
    wins = 0
    with torch.no_grad():
        for i in range(starts):
            obs, _ = env.reset(seed=seed0 + i)
            agents = list(obs)
            h = torch.zeros(len(agents), net.lstm.hidden_size)
            c = torch.zeros_like(h)
            while True:
                x = torch.from_numpy(np.stack([obs[a] for a in agents])).unsqueeze(1)
                out, h, c = net(x, h, c)
                act = net.policy(out[:, 0]).argmax(dim=1).tolist()
                obs, _, term, trunc, _ = env.step(dict(zip(agents, act)))
                if any(term.values()):
                    wins += 1
                    break
                if any(trunc.values()) or not obs:
                    break
    return wins / max(starts, 1)


def firmware_vs_torch(net, blob, settings, rows=2000, seed=3):
    """The fixed-point engine on ``blob`` against PyTorch's own forward pass of ``net``, on
    observations of a random-action roll-out, each row from a fresh state (what
    ``FixedPoint.probs`` computes): argmax agreement and the largest probability error."""
    import torch

    from ganglion.envs import HexapodLegs
    from ganglion.policy import FixedPoint

    env = HexapodLegs(**settings)
    rng = np.random.default_rng(seed)
    xs = []
    obs, _ = env.reset(seed=seed)
    while len(xs) < rows:
        xs.extend(obs.values())
        obs, _, term, trunc, _ = env.step({a: int(rng.integers(3)) for a in obs})
        if any(term.values()) or any(trunc.values()) or not obs:
            obs, _ = env.reset()
    x = np.stack(xs[:rows]).astype(np.float32)
    with torch.no_grad():
        z = torch.zeros(rows, net.lstm.hidden_size)
        out, _, _ = net(torch.from_numpy(x).unsqueeze(1), z, z.clone())
        pt = torch.softmax(net.policy(out[:, 0]), dim=1).numpy()
    fx = FixedPoint(blob).probs(x)
    return {
        "rows": rows,
        "argmax_agreement": float((pt.argmax(1) == fx.argmax(1)).mean()),
        "max_prob_error": float(np.abs(pt - fx).max()),
    }


# ----------------------------------------------------------------------------------- train


def train(a):
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    import ray
    import torch
    from ray.rllib.algorithms.appo import APPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    import ganglion.policy
    from ganglion.envs import HexapodLegs

    torch.set_num_threads(1)
    settings = {"preset": a.preset, "terrain": a.terrain}
    os.makedirs(a.out, exist_ok=True)
    ray.init(address=a.address, include_dashboard=False, log_to_driver=False,
             runtime_env={"env_vars": {"OMP_NUM_THREADS": "1"}})
    register_env("hexapod_legs", lambda cfg: ParallelPettingZooEnv(HexapodLegs(**cfg)))
    module = _module_class()
    config = (
        APPOConfig()
        .environment("hexapod_legs", env_config=settings)
        .env_runners(num_env_runners=a.env_runners, num_envs_per_env_runner=a.envs_per_runner,
                     rollout_fragment_length=50, num_cpus_per_env_runner=1)
        .learners(num_learners=0)
        .multi_agent(policies={"leg"}, policy_mapping_fn=lambda aid, *args, **kw: "leg")
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={
            "leg": RLModuleSpec(module_class=module,
                                model_config={"width": a.width, "max_seq_len": a.seq_len}),
        }))
        .training(lr=a.lr, gamma=a.gamma, entropy_coeff=a.entropy, vf_loss_coeff=0.5,
                  grad_clip=40.0, train_batch_size_per_learner=a.batch)
        .callbacks(_callbacks_class())
        .debugging(seed=a.seed)
    )
    algo = config.build_algo()
    HexNet = _hexnet_class()
    local = HexNet(7, 3, a.width)

    cols = ["iteration", "episodes", "env_steps", "stabilized_sampled", "leg_reward_mean",
            "eval_success", "wall_s"]
    converged, kept, next_eval, t0 = None, None, a.eval_every, time.time()
    best = (-1.0, None)
    with open(os.path.join(a.out, "metrics.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        it = 0
        while True:
            it += 1
            r = algo.train()
            er = r.get("env_runners", {})
            episodes = int(er.get("num_episodes_lifetime", 0))
            steps = int(er.get("num_env_steps_sampled_lifetime", 0))
            stab = er.get("stabilized", float("nan"))
            legs = er.get("agent_episode_returns_mean", {}) or {}
            leg_r = float(np.mean(list(legs.values()))) if legs else float("nan")
            ev = None
            if episodes >= next_eval or episodes >= a.episodes:
                local.load_state_dict(_net_state(algo))
                ev = greedy_success(local, settings, a.eval_starts)
                next_eval = episodes + a.eval_every
                if ev > best[0]:
                    best = (ev, {k: v.clone() for k, v in local.state_dict().items()})
                if ev >= a.target and converged is None:
                    converged = episodes
                    kept = ev
            row = [it, episodes, steps, f"{stab:.3f}", f"{leg_r:.3f}",
                   "" if ev is None else f"{ev:.3f}", f"{time.time() - t0:.1f}"]
            w.writerow(row)
            f.flush()
            print(" ".join(f"{c}={v}" for c, v in zip(cols, row) if v != ""), flush=True)
            if converged is not None or episodes >= a.episodes:
                break
    wall = time.time() - t0
    algo.save_to_path(os.path.abspath(os.path.join(a.out, "checkpoint")))
    algo.stop()
    ray.shutdown()

    # The policy kept: the last evaluated one if it converged, else the best evaluated.
    sd = local.state_dict() if converged is not None else best[1]
    torch.save(sd, os.path.join(a.out, "leg_state_dict.pt"))
    local.load_state_dict(sd)
    blob, rep = ganglion.policy.export(sd, "hexapod", preset=a.preset, report=True)
    with open(os.path.join(a.out, "policy.gnw"), "wb") as f:
        f.write(blob)
    fw = firmware_vs_torch(local, blob, settings)
    final = greedy_success(local, settings, a.eval_starts, seed0=20_000)
    summary = {
        "terrain": a.terrain, "env_runners": a.env_runners, "seed": a.seed,
        "episodes_to_target": converged, "target": a.target,
        "episodes": episodes, "env_steps": steps, "wall_s": round(wall, 1),
        "kept_eval_success": kept if converged is not None else best[0],
        "fresh_eval_success": final, "blob_bytes": len(blob),
        "export_report": {k: (float(v) if isinstance(v, (int, float)) else v)
                          for k, v in rep.items()},
        "firmware_vs_torch": fw,
    }
    with open(os.path.join(a.out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    print(json.dumps(summary, indent=2))


def load_policy(path):
    """The leg policy's ``HexNet`` tensors from an RLlib checkpoint directory (``train``'s
    ``checkpoint/``: the learner's module state, a pickle of NumPy arrays, read without Ray)
    or from a ``torch.save``d state dict (``leg_state_dict.pt``)."""
    if os.path.isdir(path):
        import pickle

        state = os.path.join(path, "learner_group", "learner", "rl_module", "leg",
                             "module_state.pkl")
        if not os.path.exists(state):
            sys.exit(f"{path}: not an RLlib checkpoint of this script (no {state})")
        with open(state, "rb") as f:
            sd = pickle.load(f)
        return {k[len("net."):]: np.asarray(v) for k, v in sd.items() if k.startswith("net.")}
    import torch

    return torch.load(path, map_location="cpu", weights_only=True)


def export(a):
    import ganglion.policy

    sd = load_policy(a.state_dict)
    blob, rep = ganglion.policy.export(sd, "hexapod", preset=a.preset, report=True)
    with open(a.out, "wb") as f:
        f.write(blob)
    print(f"{a.out}: {len(blob)} bytes; {rep}")


def main():
    a = _args()
    if a.cmd == "train":
        train(a)
    else:
        export(a)
    return 0


if __name__ == "__main__":
    sys.exit(main())
