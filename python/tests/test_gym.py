"""The Gymnasium environments: the checker, determinism, the same simulation, vector stepping, bad input."""

import json
import math

import numpy as np
import pytest

# The environments are an extra (`pip install "./python[gym]"`): without Gymnasium, skip.
gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

import gradient_nbv as nbv
from gradient_nbv.envs import TargetedNodeEnv, TargetedNodeVectorEnv


def rollout(env, seed, actions, options=None):
    obs, info = env.reset(seed=seed, options=options)
    out = [(obs, None, info)]
    for a in actions:
        obs, reward, terminated, truncated, info = env.step(a)
        out.append((obs, reward, info))
        if terminated:
            break
    return out


def same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    return a == b or (isinstance(a, float) and math.isnan(a) and math.isnan(b))


@pytest.mark.parametrize("env_id", ["gradient_nbv/TargetedNode-v0", "gradient_nbv/Occlusion-v0"])
def test_the_registered_environments_pass_the_checker(env_id):
    env = gym.make(env_id, quick=True, fidelity="learning", views=2, render_mode="rgb_array")
    check_env(env.unwrapped, skip_render_check=False)
    env.reset(seed=1)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0
    env.close()


def test_images_are_observations_when_asked():
    env = TargetedNodeEnv(quick=True, fidelity="learning", views=1, images=True)
    obs, _ = env.reset(seed=2)
    assert obs["rgb"].shape == (135, 240, 3) and obs["depth_m"].shape == (135, 240) and obs["nodes"].shape == (135, 240)
    assert env.observation_space.contains(obs)
    env.close()


def test_the_same_seed_and_actions_give_the_same_bits():
    actions = [np.array(a) for a in np.random.default_rng(7).uniform(-1, 1, size=(5, 6))]
    runs = []
    for _ in range(2):
        env = TargetedNodeEnv(quick=True, fidelity="learning")
        runs.append(rollout(env, 11, actions))
        env.close()
    assert len(runs[0]) == len(runs[1]) == 6
    assert all(same(a, b) for a, b in zip(runs[0], runs[1]))


def test_the_viewpoints_sampling_took_give_its_metrics_and_the_return_is_the_coverage_gain():
    config = nbv.experiment_config("nodes", 4, quick=True)
    config["planner"] = "sampling"
    reference = nbv.run_trial(config)
    env = TargetedNodeEnv(quick=True, action="viewpoint")
    steps = rollout(env, 0, [np.array(v.camera_m + v.target_m) for v in reference.views[1:]], {"trial": 4, "experiment_seed": 0})
    metrics = [s[2] for s in steps]
    for ours, theirs in zip(metrics, reference.views):
        for field in ("roi_coverage", "f1", "recall", "precision", "camera_m", "target_m", "trajectory_m", "target_detected"):
            assert ours[field] == getattr(theirs, field), field
    total = sum(s[1] for s in steps[1:])
    assert total == pytest.approx(reference.views[-1].roi_coverage - reference.views[0].roi_coverage, abs=1e-9)
    env.close()


def test_each_world_of_the_vector_env_equals_the_same_world_stepped_alone():
    actions = np.random.default_rng(3).uniform(-1, 1, size=(7, 2, 6))
    vec = TargetedNodeVectorEnv(2, quick=True, fidelity="learning", views=3)
    obs, _ = vec.reset(seed=20)
    vec_steps = [obs]
    rewards = []
    for a in actions:
        obs, r, term, trunc, info = vec.step(a)
        vec_steps.append(obs)
        rewards.append(r)
    vec.close()
    for i in range(2):
        env = TargetedNodeEnv(quick=True, fidelity="learning", views=3)
        obs, _ = env.reset(seed=20 + i)
        assert same(obs, {k: v[i] for k, v in vec_steps[0].items()})
        done = False
        for t, a in enumerate(actions):
            if done:  # next-step autoreset: the world's new episode starts, as a fresh reset would
                obs, _ = env.reset()
                r = 0.0
                done = False
            else:
                obs, r, done, _, _ = env.step(a[i])
            assert same(obs, {k: v[i] for k, v in vec_steps[t + 1].items()}), f"world {i} step {t}"
            assert rewards[t][i] == r
        env.close()


def test_sequential_episodes_walk_the_experiments_trials_and_a_policy_is_a_planner(tmp_path):
    env = TargetedNodeEnv(quick=True, episodes="sequential", views=1)
    seen = []
    for _ in range(3):
        _, info = env.reset()
        seen.append(info["trial"])
    assert seen == [0, 1, 2]
    env.close()
    out = tmp_path / "nodes.jsonl"
    zero = lambda obs: np.zeros(6)  # noqa: E731 - a policy that keeps the viewpoint
    nbv.run_experiment("nodes", env.as_planner(zero), name="still", quick=True, shard=(1, 9), out=out)
    lines = [json.loads(l) for l in out.read_text().splitlines()]
    assert [l["trial"] for l in lines] == [0, 9] and all(l["planner"] == "still" for l in lines)
    assert all(v["camera_m"] == l["views"][0]["camera_m"] for l in lines for v in l["views"])


def test_bad_input_raises_the_right_errors():
    env = TargetedNodeEnv(quick=True, fidelity="learning", views=1)
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(6))
    env.reset(seed=0)
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.inf, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(np.zeros(5))
    with pytest.raises(TypeError, match="dtype"):
        env.step(np.array(["a"] * 6))
    with pytest.raises(ValueError, match="option"):
        env.reset(options={"trail": 3})
    with pytest.raises(ValueError, match="trial"):
        env.reset(options={"trial": 99})
    env.reset(seed=0)
    _, _, terminated, _, _ = env.step(np.zeros(6))
    assert terminated
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.zeros(6))
    u = None
    env.reset(seed=0)
    u = env.utility(env.trial.state.viewpoint, gradient=True)
    assert u.gradient.shape == (6,)
    env.close()
    with pytest.raises(ValueError, match="map_voxels"):
        TargetedNodeEnv(map_voxels=7)
    with pytest.raises(ValueError, match="action"):
        TargetedNodeEnv(action="jump")
    with pytest.raises(ValueError, match="fidelity"):
        TargetedNodeEnv(fidelity="ultra")
    with pytest.raises(TypeError):
        TargetedNodeEnv(viewz=3)


def test_an_episode_can_be_recorded(tmp_path):
    env = TargetedNodeEnv(quick=True, fidelity="learning", views=1, record_dir=str(tmp_path))
    env.reset(seed=0)
    _, _, terminated, _, _ = env.step(np.zeros(6))
    assert terminated
    env.close()
    (recording,) = tmp_path.glob("episode-*.rrd")
    assert recording.stat().st_size > 10_000, "the episode's recording holds its views"


def test_make_vec_builds_the_vector_environment():
    envs = gym.make_vec(
        "gradient_nbv/Occlusion-v0", num_envs=2, vectorization_mode="vector_entry_point", fidelity="learning", views=1
    )
    assert isinstance(envs, TargetedNodeVectorEnv)
    obs, _ = envs.reset(seed=0)
    assert obs["viewpoint"].shape == (2, 6) and envs.observation_space.contains(obs)
    _, rewards, terminated, _, _ = envs.step(np.zeros((2, 6)))
    assert terminated.all() and rewards.shape == (2,)
    envs.close()


def test_the_sb3_adapter_steps_seeds_and_resets_in_the_same_step():
    from gradient_nbv.sb3 import SB3VecEnv

    settings = dict(quick=True, fidelity="learning", views=2, map_voxels=5, experiment_seeds=(3, 1 << 20))
    runs = []
    for _ in range(2):
        env = SB3VecEnv(2, **settings)
        env.seed(5)
        obs = env.reset()
        assert set(obs) == set(env.observation_space.spaces)
        assert obs["occupancy"].shape == (2, 5, 5, 5) and obs["viewpoint"].shape == (2, 6)
        rng = np.random.default_rng(0)
        trace, episodes = [], 0
        for _ in range(150):
            obs, rewards, dones, infos = env.step(rng.uniform(-1, 1, (2, 6)))
            assert rewards.shape == (2,) and dones.shape == (2,) and len(infos) == 2
            for i in range(2):
                if dones[i]:
                    episodes += 1
                    # The returned observation is the next episode's view 0; the last one is kept.
                    assert obs["view"][i] == 0 and infos[i]["terminal_observation"]["view"] == 2
                    assert 3 <= infos[i]["experiment_seed"] < 1 << 20
                else:
                    assert obs["view"][i] == infos[i]["view"] > 0
            trace.append((obs["viewpoint"].copy(), rewards.copy(), dones.copy()))
        env.close()
        # Two views an episode: every second step of each world ends an episode.
        assert episodes == 150
        runs.append(trace)
    assert all(np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1]) for a, b in zip(*runs)), "same seed, same bits"


def test_the_vector_env_takes_a_seed_and_options_per_world():
    vec = TargetedNodeVectorEnv(2, quick=True, fidelity="learning", views=1)
    _, infos = vec.reset(seed=[7, None], options=[{"trial": 3, "experiment_seed": 4}, None])
    assert infos["trial"][0] == 3 and infos["experiment_seed"][0] == 4
    with pytest.raises(ValueError, match="one per world"):
        vec.reset(seed=[1, 2, 3])
    vec.close()
    single = TargetedNodeEnv(quick=True, fidelity="learning", views=1)
    _, a = single.reset(seed=7)
    vec = TargetedNodeVectorEnv(2, quick=True, fidelity="learning", views=1)
    _, b = vec.reset(seed=[9, 7])
    assert b["trial"][1] == a["trial"] and b["experiment_seed"][1] == a["experiment_seed"]
    vec.close()
    single.close()


def test_the_path_cost_takes_lambda_times_the_metres_moved():
    runs = {}
    for cost in (0.0, 10.0):
        env = TargetedNodeEnv(quick=True, fidelity="learning", views=1, path_cost_per_m=cost)
        env.reset(seed=4)
        _, reward, _, _, info = env.step(np.ones(6))
        runs[cost] = (reward, info["trajectory_m"])
        env.close()
    assert runs[0.0][1] == runs[10.0][1] > 0
    assert runs[10.0][0] == pytest.approx(runs[0.0][0] - 10.0 * runs[0.0][1], abs=1e-12)
    with pytest.raises(ValueError, match="path_cost_per_m"):
        TargetedNodeEnv(path_cost_per_m=-1.0)


def test_views_are_scored_at_the_papers_fidelity_and_skipped_at_the_learning_presets():
    for fidelity, score_views, scored in (("learning", None, False), ("learning", True, True), ("paper", None, True)):
        env = TargetedNodeEnv(quick=True, fidelity=fidelity, views=1, score_views=score_views)
        env.reset(seed=0)
        _, _, _, _, info = env.step(np.zeros(6))
        assert (info["utility"] is not None) == scored, (fidelity, score_views, info["utility"])
        env.close()
