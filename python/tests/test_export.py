"""``ganglion.policy.export``: a PyTorch-style state dict of the paper's networks to a blob."""

import numpy as np
import pytest

from ganglion.envs import RobotVectorEnv
from ganglion.policy import FixedPoint, export


def _rng_dict(shapes, seed, scale=0.3):
    rng = np.random.default_rng(seed)
    return {k: rng.uniform(-scale, scale, size=s).astype(np.float32) for k, s in shapes.items()}


def snake_state_dict(seed=1):
    sizes = [7, 9, 9, 9, 9]
    shapes = {}
    # nn.Sequential(Linear, ReLU6, Linear, ReLU6, Linear, ReLU6, Linear): indices 0, 2, 4, 6.
    for i, (a, b) in enumerate(zip(sizes, sizes[1:])):
        shapes[f"actor.{2 * i}.weight"] = (b, a)
        shapes[f"actor.{2 * i}.bias"] = (b,)
    return _rng_dict(shapes, seed, 0.6)


def snake_forward(sd, x):
    h = x
    for i in range(4):
        h = h @ sd[f"actor.{2 * i}.weight"].T + sd[f"actor.{2 * i}.bias"]
        if i < 3:
            h = np.clip(h, 0.0, 6.0)
    e = np.exp(h - h.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def hexnet_state_dict(hd=16, n=16, seed=2):
    shapes = {}
    for i in range(6):
        shapes[f"dense.{i}.weight"] = (hd, 7 if i == 0 else hd)
        shapes[f"dense.{i}.bias"] = (hd,)
    shapes.update({
        "lstm.weight_ih_l0": (4 * n, hd),
        "lstm.weight_hh_l0": (4 * n, n),
        "lstm.bias_ih_l0": (4 * n,),
        "lstm.bias_hh_l0": (4 * n,),
        "policy.weight": (3, n), "policy.bias": (3,),
        "value.weight": (1, n), "value.bias": (1,),
        "aux.weight": (2, n), "aux.bias": (2,),
    })
    return _rng_dict(shapes, seed)


def hexnet_first_tick(sd, x):
    """PyTorch's HexNet on one tick from a zero LSTM state (gates i, f, g, o)."""
    relu = lambda v: np.maximum(v, 0.0)
    lin = lambda k, v: v @ sd[f"{k}.weight"].T + sd[f"{k}.bias"]
    a0 = lin("dense.0", x)
    h = relu(lin("dense.3", relu(lin("dense.2", relu(lin("dense.1", a0))))))
    a5 = relu(lin("dense.5", relu(lin("dense.4", h) + a0)))
    z = a5 @ sd["lstm.weight_ih_l0"].T + sd["lstm.bias_ih_l0"] + sd["lstm.bias_hh_l0"]
    i, f, g, o = np.split(z, 4, axis=1)
    sig = lambda v: 1.0 / (1.0 + np.exp(-v))
    c = sig(i) * np.tanh(g)
    hh = sig(o) * np.tanh(c)
    logits = lin("policy", hh)
    e = np.exp(logits - logits.max(axis=1, keepdims=True))
    return e / e.sum(axis=1, keepdims=True)


def test_a_snake_actor_state_dict_runs_in_the_firmware_engine():
    sd = snake_state_dict()
    blob, rep = export(sd, "snake-actor", report=True)
    # A random network has near-ties, where the argmax may flip: the probabilities are the check.
    assert rep["samples"] > 100 and rep["max_prob_error"] < 0.03, rep
    fp = FixedPoint(blob)
    assert (fp.inputs, fp.actions) == (7, 9)
    x = np.random.default_rng(5).uniform(-1, 1, size=(200, 7)).astype(np.float32)
    x[:, 2] *= 8.0  # the spatial frequency spans about 0..9.4
    err = np.abs(fp.probs(x) - snake_forward(sd, x)).max()
    assert err < 0.05, err
    # Given calibration rows instead of roll-outs.
    blob2 = export(sd, "snake-actor", calibration=x)
    assert FixedPoint(blob2).actions == 9


def test_a_hexnet_state_dict_runs_in_the_firmware_engine():
    sd = hexnet_state_dict()
    blob, rep = export(sd, "hexapod", report=True, episodes=1)
    assert rep["samples"] > 0 and rep["max_prob_error"] < 0.1, rep
    fp = FixedPoint(blob)
    assert (fp.inputs, fp.actions) == (7, 3)
    # Observations from the robot, each row from a fresh state (one tick of the LSTM).
    venv = RobotVectorEnv("hexapod", 1, max_ticks=40)
    obs, _ = venv.reset(seed=3)
    rows = [obs[0]]
    for t in range(30):
        obs, *_ = venv.step(np.full((1, 6), t % 3))
        rows.append(obs[0])
    x = np.concatenate(rows).astype(np.float32)
    err = np.abs(fp.probs(x) - hexnet_first_tick(sd, x)).max()
    assert err < 0.05, err


def test_another_networks_state_dict_is_refused():
    sd = hexnet_state_dict()
    del sd["value.bias"]
    with pytest.raises(ValueError, match="value.bias"):
        export(sd, "hexapod")
    with pytest.raises(ValueError, match="architecture"):
        export(sd, "cartpole")
    bad = snake_state_dict()
    bad["actor.0.weight"] = np.zeros((9, 6), np.float32)
    with pytest.raises(ValueError, match="shape"):
        export(bad, "snake-actor")


def _load_example():
    """examples/rllib_hexapod.py as a module (its top level needs only NumPy; Ray and torch
    are imported inside the functions that use them)."""
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parents[2] / "examples" / "rllib_hexapod.py"
    spec = importlib.util.spec_from_file_location("rllib_hexapod", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_the_rllib_examples_checkpoint_reader_gives_exports_state_dict(tmp_path):
    """The RLlib example's `export CHECKPOINT` path without Ray: a checkpoint directory laid
    out as RLlib 2.61 saves the learner's module (`module_state.pkl`, an OrderedDict of NumPy
    arrays named `net.*`, beside the target network's `_old_net.*`) reads back as the HexNet
    state dict, and exports to the same blob as that state dict."""
    import collections
    import pickle

    ex = _load_example()
    sd = hexnet_state_dict(seed=5)
    state = collections.OrderedDict()
    for k, v in sd.items():
        state[f"net.{k}"] = v
        state[f"_old_net.{k}"] = v * 0.5
    leg = tmp_path / "checkpoint" / "learner_group" / "learner" / "rl_module" / "leg"
    leg.mkdir(parents=True)
    with open(leg / "module_state.pkl", "wb") as f:
        pickle.dump(state, f)
    got = ex.load_policy(str(tmp_path / "checkpoint"))
    assert sorted(got) == sorted(sd)
    for k in sd:
        np.testing.assert_array_equal(got[k], sd[k])
    assert export(got, "hexapod", episodes=1) == export(sd, "hexapod", episodes=1)
    with pytest.raises(SystemExit, match="not an RLlib checkpoint"):
        ex.load_policy(str(tmp_path))
