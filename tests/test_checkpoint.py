"""Exact-resume checkpoints: bit-identical continuation in a new process, atomic writes, clear errors."""

import os
import subprocess
import sys
import textwrap
import warnings
import zipfile

import gymnasium as gym
import pytest
import torch as th
from stable_baselines3.common.env_util import make_vec_env
from stable_baselines3.common.vec_env import SubprocVecEnv

from sb3_diffrep import DiffRepSAC
from sb3_diffrep.checkpoint import ResumableCheckpointCallback, load_checkpoint, read_checkpoint, save_checkpoint
from tests.conftest import flatten, tiny_kwargs

_SCRIPT = textwrap.dedent("""
    import sys
    import torch as th
    th.set_num_threads(1)
    from sb3_diffrep import DiffRepSAC
    from sb3_diffrep.checkpoint import ResumableCheckpointCallback, load_checkpoint
    from tests.conftest import tiny_kwargs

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
