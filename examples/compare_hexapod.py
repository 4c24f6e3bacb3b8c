#!/usr/bin/env python3
"""RLlib APPO against ganglion's own trainer on the same hexapod environment: episodes, env
steps and wall time to the first greedy evaluation at >= 90 % (20 random starts stabilized),
per seed and as mean ± sd.

    python examples/compare_hexapod.py --seeds 1 2 3 --out runs/compare

Both train the paper's per-leg network on the 10° slope of ``paper-hexapod`` with Eq. 18's
reward (``reward = "paper"``: the Python environment pays rewards tick by tick and refuses
the code's filtered form, which looks 4 ticks ahead), on this machine's cores: ganglion's
A3C (``ganglion train hexapod``, every leg a worker, evaluation every 8 episodes) and
``examples/rllib_hexapod.py`` (APPO, ``--env-runners`` env runners, evaluation every
``--eval-every`` episodes, so its episode count is known to that resolution). An existing
run directory is read, not trained again. Needs the venv of examples/README.md and a built
``ganglion`` (``cargo build --release``).
"""

import argparse
import csv
import json
import math
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)


def _args():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[1])
    p.add_argument("--out", default="runs/compare")
    p.add_argument("--ganglion", default=os.path.join(ROOT, "target/release/ganglion"))
    p.add_argument("--ganglion-episodes", type=int, default=300)
    p.add_argument("--rllib-episodes", type=int, default=3000)
    p.add_argument("--env-runners", type=int, default=2)
    p.add_argument("--eval-every", type=int, default=48)
    p.add_argument("--only", choices=["ganglion", "rllib"], default=None)
    return p.parse_args()


def eq18_preset(out):
    """paper-hexapod with Eq. 18's reward, written next to the runs."""
    src = open(os.path.join(ROOT, "host/presets/paper-hexapod.toml")).read()
    lines = []
    for line in src.splitlines():
        if line.startswith("reward = "):
            line = 'reward = "paper"'
        elif line.startswith("name = "):
            line = 'name = "paper-hexapod-eq18"'
        lines.append(line)
    text = "\n".join(lines) + "\n"
    if 'reward = "paper"' not in text:
        sys.exit("host/presets/paper-hexapod.toml has no `reward = ` line to change")
    path = os.path.join(out, "paper-hexapod-eq18.toml")
    with open(path, "w") as f:
        f.write(text)
    return path


def rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def ganglion_run(a, seed, preset):
    d = os.path.join(a.out, f"ganglion-s{seed}")
    if not os.path.exists(os.path.join(d, "metrics.csv")):
        subprocess.run([a.ganglion, "train", "hexapod", "--preset", preset,
                        "--episodes", str(a.ganglion_episodes), "--seed", str(seed),
                        "--run-dir", d], check=True)
    steps, hit = 0, None
    for r in rows(os.path.join(d, "metrics.csv")):
        steps += int(float(r["ticks"]))
        ev = r.get("eval_success", "")
        if hit is None and ev not in ("", "nan") and float(ev) >= 0.9:
            hit = (int(r["episode"]), steps, float(r["wall_s"]))
    return hit


def rllib_run(a, seed):
    d = os.path.join(a.out, f"rllib-s{seed}")
    if not os.path.exists(os.path.join(d, "summary.json")):
        subprocess.run([sys.executable, os.path.join(HERE, "rllib_hexapod.py"), "train",
                        "--terrain", "slope:10", "--episodes", str(a.rllib_episodes),
                        "--env-runners", str(a.env_runners), "--eval-every", str(a.eval_every),
                        "--envs-per-runner", "4", "--seed", str(seed), "--out", d], check=True)
    for r in rows(os.path.join(d, "metrics.csv")):
        ev = r.get("eval_success", "")
        if ev not in ("", "nan") and float(ev) >= 0.9:
            return (int(r["episodes"]), int(r["env_steps"]), float(r["wall_s"]))
    return None


def stats(xs):
    xs = [x for x in xs if x is not None]
    if not xs:
        return "not reached"
    m = sum(xs) / len(xs)
    sd = math.sqrt(sum((x - m) ** 2 for x in xs) / (len(xs) - 1)) if len(xs) > 1 else 0.0
    return f"{m:.0f} ± {sd:.0f} (n={len(xs)})"


def main():
    a = _args()
    os.makedirs(a.out, exist_ok=True)
    preset = eq18_preset(a.out)
    res = {"ganglion": {}, "rllib": {}}
    for s in a.seeds:
        if a.only in (None, "ganglion"):
            res["ganglion"][s] = ganglion_run(a, s, preset)
        if a.only in (None, "rllib"):
            res["rllib"][s] = rllib_run(a, s)
    print("first greedy evaluation >= 90 % on the 10° slope (episodes, env steps, wall s):")
    for who, per in res.items():
        for s, hit in per.items():
            print(f"  {who:8} seed {s}: " + ("not reached" if hit is None else
                  f"episode {hit[0]}, {hit[1]} steps, {hit[2]:.0f} s"))
        if per:
            hits = list(per.values())
            print(f"  {who:8} mean ± sd: episodes {stats([h and h[0] for h in hits])}, "
                  f"steps {stats([h and h[1] for h in hits])}, "
                  f"wall {stats([h and h[2] for h in hits])} s")
    with open(os.path.join(a.out, "compare.json"), "w") as f:
        json.dump({w: {str(s): h for s, h in p.items()} for w, p in res.items()}, f, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
