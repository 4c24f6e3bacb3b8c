"""The robots as PettingZoo and Gymnasium environments, checked with the peers' own suites."""

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from pettingzoo.test import parallel_api_test, parallel_seed_test

from ganglion import _native
from ganglion.envs import (
    HexapodLegs,
    HexapodRobot,
    RobotVectorEnv,
    SnakeRobot,
    SnakeWindows,
)


def test_pettingzoo_parallel_api_hexapod():
    parallel_api_test(HexapodLegs(max_ticks=40), num_cycles=200)


def test_pettingzoo_parallel_api_snake():
    parallel_api_test(SnakeWindows(seconds=1.0), num_cycles=200)


def test_pettingzoo_parallel_seed_test():
    parallel_seed_test(lambda: HexapodLegs(max_ticks=30))
    parallel_seed_test(lambda: SnakeWindows(seconds=0.5, starts="random"))


def test_gymnasium_env_checker():
    check_env(HexapodRobot(max_ticks=30), skip_render_check=True)
    check_env(SnakeRobot(seconds=0.5), skip_render_check=True)


def test_agents_observations_and_actions_are_the_papers():
    legs = HexapodLegs()
    assert legs.possible_agents == [f"leg_{i}" for i in range(6)]
    assert legs.action_space("leg_0").n == 3
    assert legs.observation_space("leg_0").shape == (7,)
    obs, infos = legs.reset(seed=3)
    assert set(obs) == set(legs.possible_agents)
    assert infos["leg_2"]["labels"].shape == (2,)
    snake = SnakeWindows()
    assert snake.possible_agents == [f"window_{i}" for i in range(6)]
    assert snake.action_space("window_0").n == 9
    assert HexapodLegs(legs=4).possible_agents == [f"leg_{i}" for i in range(4)]


def _episode(robot, seed, actions):
    robot.reset(seed)
    paid = []
    for t in range(10_000):
        _, r, term, trunc = robot.step(actions(t, robot.agents))
        paid.append(r)
        if term or trunc:
            break
    return np.array(paid), np.array(robot.episode_rewards())


@pytest.mark.parametrize(
    "make",
    [
        lambda: _native.Robot.hexapod(max_ticks=60, terrain="slope:10"),
        lambda: _native.Robot.hexapod(max_ticks=60, reward="paper", clean=True),
        lambda: _native.Robot.snake(seconds=1.0, reward="paper"),
        lambda: _native.Robot.snake(seconds=1.0),
    ],
)
def test_step_rewards_are_the_episode_rewards(make):
    """What the steps paid, tick by tick, is what the environment computes over the whole
    episode (the rewards are causal)."""
    paid, total = _episode(make(), 5, lambda t, n: [(t + i) % 3 for i in range(n)])
    assert paid.shape == total.T.shape
    np.testing.assert_array_equal(paid, total.T)


def test_the_codes_hexapod_reward_is_refused():
    with pytest.raises(ValueError, match="looks ahead"):
        HexapodLegs(reward="code")


def test_bad_settings_and_actions_say_what_is_wrong():
    with pytest.raises(ValueError, match="no-such-preset"):
        HexapodLegs(preset="no-such-preset")
    with pytest.raises(ValueError, match="starts"):
        SnakeWindows(starts="anywhere")
    with pytest.raises(ValueError, match="seconds"):
        SnakeWindows(seconds=0)
    robot = _native.Robot.hexapod(max_ticks=5)
    robot.reset(1)
    with pytest.raises(ValueError, match="5 actions for 6 agents"):
        robot.step([1] * 5)
    with pytest.raises(ValueError, match="action 3"):
        robot.step([3] * 6)
    with pytest.raises(ValueError, match="action -1"):
        robot.step([-1] * 6)
    legs = HexapodLegs(max_ticks=5)
    legs.reset(seed=0)
    with pytest.raises(ValueError, match="no action for leg_5"):
        legs.step({f"leg_{i}": 1 for i in range(5)})


def test_episodes_are_deterministic_by_seed():
    def run(seed):
        robot = _native.Robot.snake(seconds=1.0, starts="random")
        obs = [robot.reset(seed)]
        for t in range(40):
            obs.append(robot.step([(t * 5 + i) % 9 for i in range(6)])[0])
        return np.array(obs)

    np.testing.assert_array_equal(run(11), run(11))
    assert not np.array_equal(run(11), run(12))


@pytest.mark.parametrize("n,threads", [(3, 2), (5, 3)])
@pytest.mark.parametrize("kind,settings", [("hexapod", {"max_ticks": 12}), ("snake", {"seconds": 0.1})])
def test_the_vector_env_is_the_robots_one_by_one(kind, settings, n, threads):
    """Stepped on the pool's threads (chunks of unequal size), each robot of the vector env
    follows exactly the single robot with its seed, and is reset at the step after its
    episode ends."""
    venv = RobotVectorEnv(kind, n, threads=threads, **settings)
    single = [RobotVectorEnv(kind, 1, threads=1, **settings) for _ in range(n)]
    seeds = [10 * (i + 1) for i in range(n)]
    obs, _ = venv.reset(seed=seeds)
    ref = [s.reset(seed=sd)[0][0] for s, sd in zip(single, seeds)]
    np.testing.assert_array_equal(obs, np.stack(ref))
    agents = venv.single_action_space.shape[0]
    ends = 0
    for t in range(60):
        acts = np.array([[(t + i + j) % 3 for j in range(agents)] for i in range(n)])
        obs, rew, term, trunc, info = venv.step(acts)
        for i, s in enumerate(single):
            o, _, te, tr, one = s.step(acts[i : i + 1])
            np.testing.assert_array_equal(obs[i], o[0])
            np.testing.assert_array_equal(info["agent_rewards"][i], one["agent_rewards"][0])
            assert (term[i], trunc[i]) == (te[0], tr[0])
        ends += int(np.sum(term | trunc))
    assert ends >= n, "every robot finished at least one episode"
    assert venv.observation_space.shape == (n, agents, 7)
