"""The Gymnasium environments: the API checker on every task, rewards from the robot's belief, seeding and
vector environments (a real fork after a trial), pictures, and the same record as the command line's trial."""

from __future__ import annotations

import dataclasses
import math
import shutil
import warnings

import numpy as np
import pytest

from conftest import MARKER, marker_policy, name_policy

gymnasium = pytest.importorskip("gymnasium")

import wbloc  # noqa: E402
import wbloc.envs  # noqa: E402  (registers the environments)
from wbloc.envs import HedacPolicy  # noqa: E402
from wbloc.experiments import SCENARIO_DIR  # noqa: E402


def _scenario(budget_s: float) -> wbloc.Scenario:
    s = wbloc.load_scenario(SCENARIO_DIR / "localization.toml")
    return dataclasses.replace(s, world=dataclasses.replace(s.world, budget_s=budget_s))


def _checked(env: gymnasium.Env) -> list[str]:
    """Gymnasium's checker on ``env``; the warnings it gives."""
    from gymnasium.utils.env_checker import check_env

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    return [str(w.message) for w in caught]


@pytest.mark.parametrize("task", sorted(wbloc.envs.TASKS))
def test_every_task_passes_the_checker_without_a_warning(task: str) -> None:
    env = gymnasium.make(task, scenario=_scenario(1.0), render_mode="rgb_array", reward="information")
    assert _checked(env) == []
    assert env.spec.max_episode_steps == wbloc.envs.MAX_EPISODE_STEPS
    assert env.action_space.dtype == np.float32 and np.all(env.action_space.high == 1)
    obs, _ = env.reset(seed=3)
    assert all(v.dtype == np.float32 and np.all(np.abs(v) <= 1) for v in obs.values())
    env.close()


def test_the_time_limit_is_the_bundled_budget() -> None:
    s = wbloc.load_scenario(SCENARIO_DIR / "localization.toml")
    assert wbloc.envs.MAX_EPISODE_STEPS == round(s.world.budget_s / s.run.dt)
    assert set(wbloc.envs.TASKS.values()) <= {v.name for v in s.variants}


def test_raw_spaces_and_the_field_pass_the_checker() -> None:
    env = gymnasium.make("wbloc/Touch-v0", scenario=_scenario(1.0), observe_field=True, spaces="raw")
    # the one warning: raw actions are joint velocities in rad/s, not normalised to [-1, 1]
    assert all("symmetric and normalized space" in w for w in _checked(env))
    obs, _ = env.reset(seed=3)
    assert obs["field"].shape == (800,) and obs["field_gradient"].shape == (800, 3)
    assert obs["q"].dtype == np.float64
    normalized = gymnasium.make("wbloc/Touch-v0", scenario=_scenario(1.0), observe_field=True)
    scaled, _ = normalized.reset(seed=3)
    lower, upper = env.unwrapped._lower, env.unwrapped._upper
    np.testing.assert_allclose(scaled["q"], 2 * (obs["q"] - lower) / (upper - lower) - 1, atol=1e-6)
    assert np.max(np.abs(scaled["field_gradient"])) == pytest.approx(1.0)
    for e in (env, normalized):
        e.close()


def _play(env: gymnasium.Env, seed: int, trial: int) -> tuple[list[float], dict, bool]:
    """An episode driven by HEDAC: its rewards, the last info and whether it terminated."""
    policy = HedacPolicy(env)
    obs, info = env.reset(seed=seed, options={"trial": trial})
    assert info["seed"] == wbloc.experiments.trial_seed(seed, trial) and info["root_seed"] == seed
    rewards, done = [], False
    while not done:
        obs, reward, terminated, truncated, info = env.step(policy(obs))
        rewards.append(reward)
        done = terminated or truncated
    return rewards, info, terminated


def test_hedac_policy_gives_the_command_lines_record_whatever_the_reward() -> None:
    s = _scenario(6.0)
    for trial, reward in ((0, "time"), (2, "swept")):
        env = gymnasium.make("wbloc/Touch-v0", scenario=s, spaces="raw", reward=reward)
        rewards, info, terminated = _play(env, s.run.seed, trial)
        expected = wbloc.run_trial(s, "links5-7", trial).to_dict()
        assert info["record"] == expected  # the belief kept for the reward stays outside the record
        assert terminated == expected["found"]
        ticks = env.unwrapped.trial.search.ticks
        if reward == "time":
            assert sum(rewards) == pytest.approx(-s.run.dt * ticks)
        if terminated:  # the detection, then the robot's touch-and-release probe (0.3 s and, within the
            # limits, a stop longer for each hold and the back-off) that located it
            panda = wbloc.Panda()
            stops = 3 * panda.motion_limits.stop_time(panda.limits.velocity, 1 / s.world.physics_hz)
            assert expected["time_s"] <= ticks * s.run.dt <= expected["time_s"] + 0.4 + stops
        else:
            assert ticks * s.run.dt == pytest.approx(6.0)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(np.zeros(7))
        env.close()


def test_hedac_policy_backs_off_a_stall_as_the_command_lines_trial_does() -> None:
    """A window so short that the arm stalls within seconds: the episode retreats as the trial does."""
    s = _scenario(4.0).with_values({"control.stall_s": 0.1, "control.stall_m": 0.05, "control.retreat_s": 0.2})
    env = gymnasium.make("wbloc/Touch-v0", scenario=s, spaces="raw")
    _, info, _ = _play(env, s.run.seed, 1)
    assert env.unwrapped.explorer.retreat.retreats > 0
    assert info["record"] == wbloc.run_trial(s, "links5-7", 1).to_dict()
    env.close()


def test_dense_rewards_add_up_to_what_the_belief_learned() -> None:
    s = _scenario(6.0)
    swept = gymnasium.make("wbloc/Touch-v0", scenario=s, reward="swept")
    rewards, _, terminated = _play(swept, 0, 0)
    belief = swept.unwrapped.tracker.belief
    assert min(rewards) >= 0 and sum(rewards) > 0
    # the swept mass, and on the touch that ends the search the rest of it
    assert sum(rewards) == pytest.approx(1.0 if terminated else belief.mass_swept)
    information = gymnasium.make("wbloc/Touch-v0", scenario=s, reward="information")
    information.reset(seed=0)
    belief = information.unwrapped.tracker.belief
    prior = belief.entropy()  # about log(volume) of the prior box: (nearly) uniform over it
    assert prior == pytest.approx(math.log(np.prod(np.subtract(belief.prior_box.upper, belief.prior_box.lower))),
                                  abs=0.05)
    rewards, _, _ = _play(information, 0, 0)
    belief = information.unwrapped.tracker.belief
    assert sum(rewards) == pytest.approx(prior - belief.entropy())
    assert sum(rewards) > 0
    for e in (swept, information):
        e.close()


def test_reset_without_a_seed_takes_the_next_trial() -> None:
    env = gymnasium.make("wbloc/Touch-v0", scenario=_scenario(0.1))
    first, _ = env.reset(seed=5)
    nxt, info = env.reset()
    again, _ = env.reset(seed=5, options={"trial": 1})
    assert info["trial"] == 1 and info["root_seed"] == 5 and not np.array_equal(first["q"], nxt["q"])
    np.testing.assert_array_equal(nxt["q"], again["q"])
    with pytest.raises(ValueError):
        env.reset(options={"trial": -1})
    env.close()


def test_the_environment_imports_no_code_its_scenario_names(tmp_path) -> None:
    """The environment explores with HEDAC whatever the variant's policy: a scenario's code is never imported."""
    path = name_policy(shutil.copy(SCENARIO_DIR / "localization.toml", tmp_path / "s.toml"), 0, marker_policy(tmp_path))
    env = gymnasium.make("wbloc/Touch-v0", scenario=path)
    env.reset(seed=0)
    assert isinstance(env.unwrapped.explorer, wbloc.Explorer) and not (tmp_path / MARKER).exists()
    env.close()


def test_unseeded_sub_environments_play_distinct_trials() -> None:
    s = _scenario(0.1)
    envs = gymnasium.vector.SyncVectorEnv([lambda: gymnasium.make("wbloc/Touch-v0", scenario=s)] * 3)
    obs, info = envs.reset()
    assert len(set(info["root_seed"])) == 3
    assert len({tuple(q) for q in obs["q"]}) == 3
    envs.close()


def test_async_vector_env_forks_after_a_trial_ran_in_this_process() -> None:
    import multiprocessing

    s = _scenario(0.2)
    wbloc.run_trial(s, "links5-7", 0)  # the compiled kernels' threads are running in this process now
    context = None if multiprocessing.get_start_method() == "fork" else "fork"  # the default on Linux to 3.13

    def make() -> gymnasium.Env:
        return gymnasium.make("wbloc/Touch-v0", scenario=s)

    actions = np.tile(np.linspace(-0.5, 0.5, 7, dtype=np.float32), (2, 1))
    results = []
    forked_envs = gymnasium.vector.AsyncVectorEnv([make] * 2, context=context)
    for envs in (forked_envs, gymnasium.vector.SyncVectorEnv([make] * 2)):
        obs, info = envs.reset(seed=3)
        assert list(info["root_seed"]) == [3, 4]
        for _ in range(3):
            obs, reward, _, _, _ = envs.step(actions)
        results.append(obs)
        envs.close()
    forked, inline = results
    for key in inline:
        np.testing.assert_array_equal(forked[key], inline[key])


def test_pictures_of_the_size_and_from_the_camera_asked() -> None:
    s = _scenario(0.1)
    env = gymnasium.make("wbloc/Touch-v0", scenario=s, render_mode="rgb_array", width=96, height=64)
    env.reset(seed=0)
    image = env.render()
    assert image.shape == (64, 96, 3) and image.dtype == np.uint8 and image.std() > 1
    other = gymnasium.make("wbloc/Touch-v0", scenario=s, render_mode="rgb_array", width=96, height=64,
                           camera={"yaw": -40.0, "distance": 2.0})
    other.reset(seed=0)
    assert not np.array_equal(other.render(), image)
    none = gymnasium.make("wbloc/Touch-v0", scenario=s)
    none.reset(seed=0)
    assert none.render() is None
    with pytest.raises(wbloc.ScenarioError, match="width"):
        gymnasium.make("wbloc/Touch-v0", scenario=s, render_mode="rgb_array", width=0)
    for e in (env, other, none):
        e.close()


@pytest.mark.slow
def test_ppo_learns_on_the_swept_reward() -> None:
    """stable-baselines3's PPO (extra ``wbloc[rl]``): the greedy policy's mean return on fixed trials rises."""
    sb3 = pytest.importorskip("stable_baselines3")
    s = _scenario(4.0)
    learner = gymnasium.make("wbloc/Touch-v0", scenario=s, reward="swept")
    judge = gymnasium.make("wbloc/Touch-v0", scenario=s, reward="swept")
    model = sb3.PPO("MultiInputPolicy", learner, n_steps=512, batch_size=128, seed=0, device="cpu")

    def mean_return() -> float:
        returns = []
        for trial in range(3):
            obs, _ = judge.reset(seed=100, options={"trial": trial})
            total, done = 0.0, False
            while not done:
                action, _ = model.predict(obs, deterministic=True)
                obs, reward, terminated, truncated, _ = judge.step(action)
                total, done = total + reward, terminated or truncated
            returns.append(total)
        return float(np.mean(returns))

    before = mean_return()
    model.learn(total_timesteps=4096)
    after = mean_return()
    assert after > before, (before, after)
    for e in (learner, judge):
        e.close()
