"""Exact-resume checkpoints: bit-identical continuation in a new process, atomic writes, clear errors."""

import os
import subprocess
import sys
import textwrap
import warnings
import zipfile

from pathlib import Path

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch as th
from gymnasium import spaces
from sb3_contrib import CrossQ
from stable_baselines3 import SAC
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.checkpoint import (
    ResumableCheckpointCallback,
    capture_env_state,
    load_checkpoint,
    read_checkpoint,
    restore_env_state,
    save_checkpoint,
)
from tests.helpers import flatten, tiny_kwargs

DATA = Path(__file__).parent / "data"

_SCRIPT = textwrap.dedent("""
    import sys
    import torch as th
    th.set_num_threads(1)
    from sb3_diffrep import DiffRepSAC
    from sb3_diffrep.checkpoint import ResumableCheckpointCallback, load_checkpoint
    from tests.helpers import tiny_kwargs

    mode, folder, env_id = sys.argv[1:4]
    total, at, options = int(sys.argv[4]), int(sys.argv[5]), eval(sys.argv[6])
    if mode == "full":
        model = DiffRepSAC("MlpPolicy", env_id, seed=0, **tiny_kwargs(**options))
        model.learn(total, callback=ResumableCheckpointCallback(at, folder, keep_last=1))
    else:
        model = load_checkpoint(f"{folder}/checkpoint_{at}_steps.ckpt", env=env_id)
        model.learn(total - at, reset_num_timesteps=False)
    th.save(model.get_parameters(), f"{folder}/{mode}.pt")
    """)


@pytest.mark.parametrize(
    "env_id, total, at, options",
    [
        ("Pendulum-v1", 1000, 600, dict()),
        ("Pendulum-v1", 1000, 600, dict(psi_target_mode="ema", ucb_coef=0.1, exploration_epsilon=0.2)),
        ("Hopper-v5", 400, 250, dict()),  # MuJoCo integration state; episodes end early, so resets are replayed too
    ],
)
def test_resume_in_a_new_process_is_bit_identical(tmp_path, env_id, total, at, options):
    script = tmp_path / "run.py"
    script.write_text(_SCRIPT)
    root = str(__import__("pathlib").Path(__file__).resolve().parents[1])
    for mode in ("full", "resume"):
        env = {**os.environ, "PYTHONPATH": root}
        arguments = [mode, str(tmp_path), env_id, str(total), str(at), repr(options)]
        subprocess.run([sys.executable, str(script), *arguments], check=True, cwd=root, env=env)
    full = flatten(th.load(tmp_path / "full.pt", weights_only=False))
    resumed = flatten(th.load(tmp_path / "resume.pt", weights_only=False))
    assert full.keys() == resumed.keys()
    assert any("representation.optimizer" in key for key in full)
    for key, value in full.items():
        if isinstance(value, th.Tensor):
            assert th.equal(value, resumed[key]), key
        else:
            assert value == resumed[key], key


def test_checkpoint_contents_and_keep_last(tmp_path):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    model.learn(350, callback=ResumableCheckpointCallback(100, tmp_path, keep_last=2))
    files = sorted(p.name for p in tmp_path.glob("*.ckpt"))
    assert files == ["checkpoint_200_steps.ckpt", "checkpoint_300_steps.ckpt"]
    manifest, members = read_checkpoint(tmp_path / "checkpoint_300_steps.ckpt")
    assert manifest["num_timesteps"] == 300 and manifest["env_captured"] and not manifest["skipped"]
    assert set(members) == {"model.zip", "replay_buffer.pkl", "state.pkl"}
    loaded = load_checkpoint(tmp_path / "checkpoint_300_steps.ckpt", env=gym.make("Pendulum-v1"))
    assert loaded.num_timesteps == 300 and loaded.replay_buffer.size() == 300
    assert loaded._last_obs is not None  # the episode in progress goes on


def test_atomic_write_leaves_the_previous_checkpoint(tmp_path, monkeypatch):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    model.learn(120)
    path = save_checkpoint(model, tmp_path / "run.ckpt")
    before = path.read_bytes()
    model.learn(30, reset_num_timesteps=False)

    original = zipfile.ZipFile.writestr

    def crash_after_first_member(self, name, data, *args, **kwargs):
        if name != "model.zip":
            raise KeyboardInterrupt("simulated crash mid-write")
        return original(self, name, data, *args, **kwargs)

    monkeypatch.setattr(zipfile.ZipFile, "writestr", crash_after_first_member)
    with pytest.raises(KeyboardInterrupt):
        save_checkpoint(model, path)
    monkeypatch.undo()
    assert path.read_bytes() == before  # the old checkpoint is intact
    assert [p.name for p in tmp_path.iterdir()] == ["run.ckpt"]  # no temporary left behind
    assert load_checkpoint(path).num_timesteps == 120


def test_truncated_and_corrupted_checkpoints_are_rejected(tmp_path):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    model.learn(120)
    data = save_checkpoint(model, tmp_path / "run.ckpt").read_bytes()
    (tmp_path / "truncated.ckpt").write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"truncated\.ckpt is not a complete checkpoint"):
        load_checkpoint(tmp_path / "truncated.ckpt")
    # a valid archive whose member does not match its checksum
    with zipfile.ZipFile(tmp_path / "run.ckpt") as source, zipfile.ZipFile(tmp_path / "tampered.ckpt", "w") as target:
        for item in source.infolist():
            content = source.read(item.filename)
            target.writestr(item.filename, content + b"x" if item.filename == "state.pkl" else content)
    with pytest.raises(ValueError, match=r"state\.pkl does not match its checksum"):
        load_checkpoint(tmp_path / "tampered.ckpt")
    with pytest.raises(FileNotFoundError, match="No checkpoint"):
        load_checkpoint(tmp_path / "missing.ckpt")


def test_mismatched_env_on_load(tmp_path):
    model = DiffRepSAC("MlpPolicy", "Pendulum-v1", seed=0, **tiny_kwargs())
    model.learn(110)
    path = save_checkpoint(model, tmp_path / "run.ckpt")
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        load_checkpoint(path, env="MountainCarContinuous-v0")
    with pytest.raises(ValueError, match="envs"):
        load_checkpoint(path, env=make_vec_env("Pendulum-v1", n_envs=2))
    # the model file itself: truncated, and another env
    model.save(tmp_path / "model.zip")
    (tmp_path / "short.zip").write_bytes((tmp_path / "model.zip").read_bytes()[:500])
    with pytest.raises(ValueError, match=r"short\.zip"):
        DiffRepSAC.load(tmp_path / "short.zip")
    with pytest.raises(ValueError, match="Observation spaces do not match"):
        DiffRepSAC.load(tmp_path / "model.zip", env=gym.make("MountainCarContinuous-v0"))


def test_subprocess_envs_are_reported_and_restart(tmp_path):
    env = make_vec_env("Pendulum-v1", n_envs=2, vec_env_cls=SubprocVecEnv, vec_env_kwargs=dict(start_method="spawn"))
    model = DiffRepSAC("MlpPolicy", env, seed=0, **tiny_kwargs())
    model.learn(120)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        path = save_checkpoint(model, tmp_path / "run.ckpt")
    assert any("cannot be captured" in str(w.message) for w in caught)
    manifest, _ = read_checkpoint(path)
    assert not manifest["env_captured"]
    loaded = load_checkpoint(path, env=make_vec_env("Pendulum-v1", n_envs=2))
    assert loaded._last_obs is None  # new episodes on the next learn()
    loaded.learn(20, reset_num_timesteps=False)
    env.close()


def test_callback_validation():
    with pytest.raises(ValueError, match="save_freq"):
        ResumableCheckpointCallback(0, "x")
    with pytest.raises(ValueError, match="keep_last"):
        ResumableCheckpointCallback(10, "x", keep_last=0)


def _assert_same_parameters(model_a, model_b) -> None:
    params_a, params_b = flatten(model_a.get_parameters()), flatten(model_b.get_parameters())
    assert params_a.keys() == params_b.keys()
    for key, value in params_a.items():
        if isinstance(value, th.Tensor):
            assert th.equal(value, params_b[key]), key
        else:
            assert value == params_b[key], key


@pytest.mark.parametrize("algorithm", [SAC, CrossQ])
def test_sb3_and_sb3_contrib_models_resume_bit_identically(tmp_path, algorithm):
    kwargs = dict(learning_starts=50, batch_size=32, policy_kwargs=dict(net_arch=[16]), seed=0)
    model = algorithm("MlpPolicy", "Pendulum-v1", **kwargs)
    model.learn(150, callback=ResumableCheckpointCallback(100, tmp_path, keep_last=None))
    assert [p.name for p in tmp_path.glob("*.ckpt")] == ["checkpoint_100_steps.ckpt"]
    resumed = load_checkpoint(tmp_path / "checkpoint_100_steps.ckpt", env="Pendulum-v1")
    assert type(resumed) is algorithm and resumed.num_timesteps == 100 and resumed.replay_buffer.size() == 100
    resumed.learn(50, reset_num_timesteps=False)
    assert resumed.num_timesteps == 150 and resumed._n_updates == model._n_updates == 100
    _assert_same_parameters(model, resumed)


class _CountingWrapper(gym.Wrapper):
    """A wrapper whose state lives in plain attributes that happen to be named ``data`` and ``model``."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.data = {"steps": 0, "resets": 0}
        self.model = np.zeros(2)  # e.g. a running reward model: (count, mean)

    def reset(self, **kwargs):
        self.data["resets"] += 1
        return super().reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        self.data["steps"] += 1
        self.model = np.array([self.model[0] + 1, self.model[1] + (reward - self.model[1]) / (self.model[0] + 1)])
        return obs, reward, terminated, truncated, info


def _counting_pendulum() -> gym.Env:
    return _CountingWrapper(gym.make("Pendulum-v1"))


def test_plain_attributes_named_model_and_data_are_restored(tmp_path):
    # learning_starts > steps: random actions only, so the test checks the env state, not the training
    model = DiffRepSAC("MlpPolicy", DummyVecEnv([_counting_pendulum]), seed=0, **tiny_kwargs(learning_starts=1000))
    model.learn(130)
    path = save_checkpoint(model, tmp_path / "run.ckpt")
    loaded = load_checkpoint(path, env=DummyVecEnv([_counting_pendulum]))
    original, restored = model.env.envs[0], loaded.env.envs[0]
    assert restored.data == original.data == {"steps": 130, "resets": 1}
    assert restored.data is not original.data
    np.testing.assert_array_equal(restored.model, original.model)
    # both runs go on alike (the episode in progress continues)
    model.learn(100, reset_num_timesteps=False)
    loaded.learn(100, reset_num_timesteps=False)
    assert restored.data == original.data == {"steps": 230, "resets": 2}
    np.testing.assert_array_equal(restored.model, original.model)
    np.testing.assert_array_equal(restored.unwrapped.state, original.unwrapped.state)


_SLIDER_XML = """
<mujoco>
  <worldbody><body><joint name="x" type="slide" axis="1 0 0"/><geom size="0.1" mass="1"/></body></worldbody>
  <actuator><motor joint="x"/></actuator>
</mujoco>
"""


class _SliderEnv(gym.Env):
    """A MuJoCo slider whose ``MjModel``/``MjData`` live under other names, next to plain ``model``/``data``."""

    def __init__(self) -> None:
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.physics_model = mujoco.MjModel.from_xml_string(_SLIDER_XML)
        self.physics = mujoco.MjData(self.physics_model)
        self.mujoco = mujoco  # a module: code, not state
        self.model = "slider-v0"
        self.data = {"steps": 0}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        mujoco.mj_resetData(self.physics_model, self.physics)
        self.physics.qpos[:] = self.np_random.uniform(-0.1, 0.1, 1)
        return np.concatenate([self.physics.qpos, self.physics.qvel]), {}

    def step(self, action):
        self.physics.ctrl[:] = action
        mujoco.mj_step(self.physics_model, self.physics)
        self.data["steps"] += 1
        return np.concatenate([self.physics.qpos, self.physics.qvel]), 0.0, False, False, {}


def test_mujoco_state_is_found_by_type_and_modules_are_not_state():
    env = DummyVecEnv([_SliderEnv])
    env.seed(0)
    env.reset()
    for _ in range(7):
        env.step(np.full((1, 1), 0.5, dtype=np.float32))
    state = capture_env_state(env)
    assert state["captured"] and not state["skipped"]  # the module is left out silently (FetchReach holds two)
    layer_state = state["envs"][0][0]
    assert {"model", "data"} <= layer_state["attributes"].keys()
    assert not {"physics", "physics_model", "mujoco"} & layer_state["attributes"].keys()
    assert set(layer_state["mujoco_state"]) == {"physics"}

    fresh = DummyVecEnv([_SliderEnv])
    fresh.reset()
    restore_env_state(fresh, state)
    original, restored = env.envs[0], fresh.envs[0]
    assert restored.physics is not original.physics and restored.physics.model is restored.physics_model
    assert restored.data == {"steps": 7} and restored.model == "slider-v0"
    for name in ("time", "qpos", "qvel", "ctrl"):
        np.testing.assert_array_equal(getattr(restored.physics, name), getattr(original.physics, name), err_msg=name)
    action = np.full((1, 1), -0.3, dtype=np.float32)
    np.testing.assert_array_equal(fresh.step(action)[0], env.step(action)[0])


@pytest.mark.parametrize(
    "env_id, name, steps, elapsed",
    [("Pendulum-v1", "pendulum", 80, 80), ("Hopper-v5", "hopper", 60, 34)],  # Hopper: in its second episode
)
def test_checkpoints_of_format_1_still_load(env_id, name, steps, elapsed):
    """
    Files written by the single-module ``sb3_diffrep/checkpoint.py`` (commit 5e6d1b7), with ``tiny_kwargs`` and
    8-unit networks, ``learning_starts=50``, ``buffer_size=100``, seed 0, ``learn(steps)``, ``save_checkpoint``.
    """
    manifest, _ = read_checkpoint(DATA / f"checkpoint_format1_{name}.ckpt")
    assert manifest["format"] == 1 and manifest["env_captured"]
    model = load_checkpoint(DATA / f"checkpoint_format1_{name}.ckpt", env=env_id)
    assert isinstance(model, DiffRepSAC) and model.num_timesteps == steps and model.replay_buffer.size() == steps
    env = model.env.envs[0]
    # the episode in progress goes on: the env is where the saved observation says
    assert env.get_wrapper_attr("_elapsed_steps") == elapsed
    np.testing.assert_allclose(env.unwrapped._get_obs(), model._last_obs[0], rtol=0, atol=1e-6)
    if env_id == "Hopper-v5":
        assert env.unwrapped.data.time == pytest.approx(elapsed * env.unwrapped.dt)  # the MuJoCo state is restored
    model.learn(20, reset_num_timesteps=False)
    assert model.num_timesteps == steps + 20


def test_checkpoint_loads_when_rl_zoo3_patched_time_limit(monkeypatch):
    """rl_zoo3 replaces gymnasium's TimeLimit by a subclass on import; a checkpoint written without it still loads."""
    import gymnasium

    class PatchedTimeLimit(gymnasium.wrappers.TimeLimit):
        pass

    monkeypatch.setattr(gymnasium.wrappers, "TimeLimit", PatchedTimeLimit)
    model = load_checkpoint(DATA / "checkpoint_format1_pendulum.ckpt", env="Pendulum-v1")
    env = model.env.envs[0]
    assert any(isinstance(layer, PatchedTimeLimit) for layer in _wrapper_chain(env))
    assert env.get_wrapper_attr("_elapsed_steps") == 80


def _wrapper_chain(env):
    layers = [env]
    while hasattr(layers[-1], "env"):
        layers.append(layers[-1].env)
    return layers


def test_vec_normalize_state_is_captured_without_warning(tmp_path):
    """VecNormalize's class_attributes (its class's members, rebuilt with it) are no state: nothing is skipped."""
    from stable_baselines3.common.vec_env import VecNormalize

    env = VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")]))
    model = DiffRepSAC("MlpPolicy", env, **tiny_kwargs(learning_starts=20))
    model.learn(30)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        path = save_checkpoint(model, tmp_path / "normalized.ckpt")
    manifest, _ = read_checkpoint(path)
    assert manifest["env_captured"] and manifest["skipped"] == []
    loaded = load_checkpoint(path, env=VecNormalize(DummyVecEnv([lambda: gym.make("Pendulum-v1")])))
    np.testing.assert_array_equal(loaded.get_vec_normalize_env().obs_rms.mean, env.obs_rms.mean)
