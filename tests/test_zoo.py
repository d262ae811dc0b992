"""End-to-end rl-zoo commands through ``python -m sb3_diffrep.zoo`` at tiny budgets."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import optuna
import pytest
import yaml

from sb3_diffrep import DiffRepCrossQ, DiffRepSAC, DiffRepTD3
from sb3_diffrep.zoo import (
    ALGO_NAME,
    convert_diffrep_sac_params,
    main,
    sample_diffrep_sac_params,
    sample_diffrep_td3_params,
    shipped_config_path,
    with_default_config,
)

# Tiny settings passed with -params: the shipped YAML entry stays in force for everything else.
TINY_PARAMS = [
    "-params",
    "learning_starts:50",
    "batch_size:32",
    "representation_updates:1",
    "n_noise_levels:100",
    "policy_kwargs:dict(net_arch=[16],psi_dim=8,psi_net_arch=[16],score_net_arch=[16],critic_net_arch=[16],rff_dim=8)",
]


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def _train(*extra):
    main(
        ["train", "--algo", ALGO_NAME, "--env", "Pendulum-v1", "-f", "logs", "--seed", "0", "-n", "200", *extra, *TINY_PARAMS]
    )


def test_default_config_injection():
    args = with_default_config(["--algo", ALGO_NAME, "--env", "Pendulum-v1"])
    assert args[-2:] == ["--conf-file", str(shipped_config_path())]
    assert with_default_config(["--algo", "sac"]) == ["--algo", "sac"]
    assert with_default_config(["--algo", ALGO_NAME, "-conf", "x.yml"]) == ["--algo", ALGO_NAME, "-conf", "x.yml"]
    # every form the zoo's argparse reads as a config of the user's own (the shipped one replaced them before)
    for config in (["-conf=x.yml"], ["--conf", "x.yml"], ["--conf-file=x.yml"], ["--conf-f", "x.yml"]):
        assert with_default_config(["--algo=" + ALGO_NAME, *config]) == ["--algo=" + ALGO_NAME, *config]
    assert with_default_config(["--al", "diffrep_td3"])[-1] == str(shipped_config_path("diffrep_td3"))


def test_train_continue_enjoy(in_tmp):
    _train("--eval-freq", "100", "--eval-episodes", "2")
    run = in_tmp / "logs" / ALGO_NAME / "Pendulum-v1_1"
    assert (run / "Pendulum-v1.zip").is_file() and (run / "best_model.zip").is_file()
    evaluations = np.load(run / "evaluations.npz")
    assert list(evaluations["timesteps"]) == [100, 200]
    config = yaml.load((run / "Pendulum-v1" / "config.yml").read_text(), Loader=yaml.UnsafeLoader)
    assert dict(config)["learning_rate"] == 1e-3  # from the shipped YAML
    model = DiffRepSAC.load(run / "Pendulum-v1.zip")
    assert model.policy.psi_dim == 8 and model.num_timesteps == 200

    # continue training from the saved agent
    _train("-i", str(run / "Pendulum-v1.zip"))
    continued = DiffRepSAC.load(in_tmp / "logs" / ALGO_NAME / "Pendulum-v1_2" / "Pendulum-v1.zip")
    # the zoo restarts the step counter on -i, but the update counter shows the training went on from the agent
    assert continued._n_updates == 2 * model._n_updates > 0

    main(["enjoy", "--algo", ALGO_NAME, "--env", "Pendulum-v1", "-f", "logs", "--no-render", "-n", "50", "--exp-id", "1"])


def test_baselines_through_the_same_entry_point(in_tmp):
    main(["train", "--algo", "sac", "--env", "Pendulum-v1", "-f", "logs", "-n", "120", "-params", "learning_starts:100"])
    assert (in_tmp / "logs" / "sac" / "Pendulum-v1_1" / "Pendulum-v1.zip").is_file()


def test_optimize_two_trials(in_tmp):
    _train(
        "-optimize", "--n-trials", "2", "--n-evaluations", "1", "--no-optim-plots", "--sampler", "random", "--pruner", "none"
    )
    reports = list((in_tmp / "logs" / ALGO_NAME).rglob("report_*.csv"))
    assert reports


def test_sampler_merges_yaml_policy_kwargs():
    from sb3_diffrep.zoo import _yaml_policy_kwargs

    _yaml_policy_kwargs.set({"psi_net_arch": [7], "psi_dim": 999})
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    trial = study.ask()
    params = sample_diffrep_sac_params(trial, 1, 1, {"using_her_replay_buffer": False, "her_kwargs": {}})
    assert params["policy_kwargs"]["psi_net_arch"] == [7]  # kept from the YAML
    assert params["policy_kwargs"]["psi_dim"] == 2 ** trial.params["psi_dim_pow"]  # sampled wins
    assert {"representation_updates", "representation_lr", "noise_schedule", "gamma", "batch_size"} <= params.keys()
    # the converter (used by --trial-id) gives the same arguments from the stored trial parameters
    converted = convert_diffrep_sac_params(trial.params)
    assert converted["representation_updates"] == params["representation_updates"]
    DiffRepSAC("MlpPolicy", "Pendulum-v1", **{k: v for k, v in params.items() if k != "policy_kwargs"})


def test_td3_sampler_adds_the_diffrep_settings_to_td3s_search_space():
    from sb3_diffrep.zoo import _yaml_policy_kwargs

    _yaml_policy_kwargs.set({"psi_net_arch": [7], "critic_net_arch": [16]})
    trial = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1)).ask()
    params = sample_diffrep_td3_params(trial, 1, 1, {"using_her_replay_buffer": False, "her_kwargs": {}})
    assert {"one_minus_gamma", "noise_type", "psi_dim_pow", "representation_updates", "noise_schedule"} <= trial.params.keys()
    assert (
        params["policy_kwargs"]["psi_net_arch"] == [7]
        and params["policy_kwargs"]["psi_dim"] == 2 ** trial.params["psi_dim_pow"]
    )
    assert "noise_type" not in params and params["representation_updates"] == trial.params["representation_updates"]
    model = DiffRepTD3(
        "MlpPolicy", "Pendulum-v1", learning_starts=20, **{k: v for k, v in params.items() if k != "learning_starts"}
    )
    model.learn(40)
    assert model.policy.psi_dim == params["policy_kwargs"]["psi_dim"]


def test_td3_trial_conversion_keeps_the_zoo_noise_keys_or_none():
    from sb3_diffrep.zoo import convert_diffrep_td3_params

    base = dict(one_minus_gamma=0.01, batch_size_pow=5, learning_rate=1e-3, train_freq=1, tau=0.005, net_arch="small")
    diffrep = dict(psi_dim_pow=5, representation_updates=2, representation_lr=1e-3, noise_schedule="vp")
    noisy = convert_diffrep_td3_params({**base, **diffrep, "noise_type": "normal", "noise_std": 0.1})
    assert (noisy["noise_type"], noisy["noise_std"]) == ("normal", 0.1) and noisy["n_noise_levels"] == 50
    quiet = convert_diffrep_td3_params({**base, **diffrep, "noise_type": None, "noise_std": 0.3})
    assert "noise_type" not in quiet and "noise_std" not in quiet and quiet["policy_kwargs"]["psi_dim"] == 32
    # a trial of a study made by 0.2 names the update count feature_updates: read under its name of today
    old_trial = {**base, **{key: diffrep[key] for key in diffrep if key != "representation_updates"}, "feature_updates": 3}
    for converted in (convert_diffrep_td3_params(old_trial), convert_diffrep_sac_params({**old_trial, "gamma": 0.99})):
        assert converted["representation_updates"] == 3 and "feature_updates" not in converted


def test_heartbeat_settings_are_checked(monkeypatch):
    from sb3_diffrep.zoo import heartbeat_storage

    assert heartbeat_storage("logs/study.log") == "logs/study.log" and heartbeat_storage(None) is None
    monkeypatch.setenv("SB3_DIFFREP_OPTUNA_HEARTBEAT", "10")
    monkeypatch.setenv("SB3_DIFFREP_OPTUNA_GRACE", "5")
    with pytest.raises(ValueError, match=r"GRACE \(5 s\) must be longer than SB3_DIFFREP_OPTUNA_HEARTBEAT \(10 s\)"):
        heartbeat_storage("sqlite:///study.db")
    monkeypatch.setenv("SB3_DIFFREP_OPTUNA_GRACE", "soon")
    with pytest.raises(ValueError, match="SB3_DIFFREP_OPTUNA_GRACE must be a whole number"):
        heartbeat_storage("sqlite:///study.db")


def test_optimize_diffrep_td3(in_tmp):
    main(
        ["train", "--algo", "diffrep_td3", "--env", "Pendulum-v1", "-f", "logs", "--seed", "0", "-n", "150", "-optimize",
         "--n-trials", "1", "--n-evaluations", "1", "--eval-episodes", "1", "--no-optim-plots", "--sampler", "random",
         "--pruner", "none", *TINY_PARAMS]
    )  # fmt: skip
    assert list((in_tmp / "logs" / "diffrep_td3").rglob("report_*.csv"))


def test_two_workers_share_a_journal_storage(in_tmp):
    storage = in_tmp / "study.log"
    command = [
        sys.executable, "-m", "sb3_diffrep.zoo", "train", "--algo", ALGO_NAME, "--env", "Pendulum-v1", "-f", "logs",
        "-n", "150", "-optimize", "--n-trials", "1", "--n-evaluations", "1", "--no-optim-plots",
        "--storage", str(storage), "--study-name", "shared", "--sampler", "random", "--pruner", "none", *TINY_PARAMS,
    ]  # fmt: skip
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    workers = [
        subprocess.Popen(command, cwd=in_tmp, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT) for _ in range(2)
    ]
    outputs = [worker.communicate(timeout=600)[0].decode() for worker in workers]
    for worker, output in zip(workers, outputs, strict=True):
        assert worker.returncode == 0, output[-3000:]
    study = optuna.load_study(
        study_name="shared", storage=optuna.storages.JournalStorage(optuna.storages.journal.JournalFileBackend(str(storage)))
    )
    assert len(study.trials) == 2
    assert all(trial.state == optuna.trial.TrialState.COMPLETE for trial in study.trials)


def test_record_video_and_plots(in_tmp):
    _train("--eval-freq", "100", "--eval-episodes", "1")
    main(
        [
            "record_video",
            "--algo",
            ALGO_NAME,
            "--env",
            "Pendulum-v1",
            "-f",
            "logs",
            "-n",
            "30",
            "--exp-id",
            "1",
            "-o",
            "videos",
        ]
    )
    assert list(Path("videos").rglob("*.mp4"))
    main(["plot_train", "-a", ALGO_NAME, "-e", "Pendulum-v1", "-f", "logs/", "-w", "1", "--save", "train.png"])
    assert Path("train.png").stat().st_size > 0


def test_yaml_entries_construct(tmp_path):
    """Every entry of the shipped YAML builds a DiffRepSAC model through the zoo's own preprocessing."""
    import argparse

    import gymnasium as gym

    from sb3_diffrep.zoo import DiffRepExperimentManager, register

    register()
    entries = yaml.safe_load(shipped_config_path().read_text())
    mujoco_v5 = [name for name in entries if name.endswith("-v5")]
    for name in ["default", "Pendulum-v1", "MountainCarContinuous-v0", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5",
                 "Ant-v5", "Humanoid-v5", "Swimmer-v5", "Reacher-v5", "InvertedPendulum-v5",
                 "InvertedDoublePendulum-v5", "Pusher-v5", "HalfCheetah-MaskedVel-v5", "Hopper-MaskedVel-v5",
                 "FetchReach-v4", "FetchPush-v4"]:  # fmt: skip
        assert name in entries, name
    for env_id in [name for name in entries if name != "default"]:
        manager = DiffRepExperimentManager(
            argparse.Namespace(), ALGO_NAME, env_id, str(tmp_path / "logs"), n_timesteps=10,
            config=str(shipped_config_path()), hyperparams={"buffer_size": 1000}, eval_freq=-1, verbose=0,
        )  # fmt: skip
        model, _ = manager.setup_experiment()
        assert isinstance(model, DiffRepSAC), env_id
        if env_id in mujoco_v5:
            assert model.variant is None and model.learning_starts == 10000 and model.ent_coef == "auto", env_id
            assert model.policy.score_model == "energy" and model.target_update_interval == 1, env_id
            # [bench]: the critic trains ψ on the tasks where it was measured without a loss (docs/results/standard.md)
            measured = env_id in ("HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5", "Reacher-v5")
            assert model.critic_trains_psi == model.policy.critic_trains_psi == measured, env_id
        if "MaskedVel" in env_id:
            assert (
                model.policy.stacked_frames == 3
                and model.policy.diffusion_target.output_dim * 3 == model.observation_space.shape[0]
            )
        if env_id.startswith("Fetch"):
            assert type(model.replay_buffer).__name__ == "HerReplayBuffer", env_id
            assert model.policy.diffusion_target.keys == ["observation"], env_id
        model.env.close()
    ant = gym.make("Ant-v5", **entries["Ant-v5"]["env_kwargs"])
    assert ant.observation_space.shape == (27,)  # MBBL's Ant observation
    assert gym.make("SlimHumanoid-v5").observation_space.shape == (45,)


@pytest.mark.parametrize("eval_env_kwargs, eval_dim", [(None, 27), ({"include_cfrc_ext_in_observation": True}, 105)])
def test_eval_env_takes_the_entry_env_kwargs(tmp_path, eval_env_kwargs, eval_dim):
    """The Ant-v5 entry trains on the 27-dim Ant; the zoo's evaluation env must see the same task unless told otherwise."""
    import argparse

    from sb3_diffrep.zoo import DiffRepExperimentManager, register

    register()
    manager = DiffRepExperimentManager(
        argparse.Namespace(),
        ALGO_NAME,
        "Ant-v5",
        str(tmp_path),
        eval_env_kwargs=eval_env_kwargs,
        config=str(shipped_config_path()),
        verbose=0,
    )
    hyperparams, _ = manager.read_hyperparameters()
    manager._preprocess_hyperparams(hyperparams)
    assert manager.create_envs(1, no_log=True).observation_space.shape == (27,)
    assert manager.create_envs(1, eval_env=True, no_log=True).observation_space.shape == (eval_dim,)


@pytest.mark.parametrize(
    "algo, tiny",
    [
        (ALGO_NAME, TINY_PARAMS[1:]),
        ("diffrep_crossq", ["learning_starts:50", "batch_size:32", "policy_kwargs:dict(net_arch=[16],psi_dim=8,rff_dim=8)"]),
        ("diffrep_td3", ["learning_starts:50", "batch_size:32", "policy_kwargs:dict(net_arch=[16],psi_dim=8,rff_dim=8)"]),
    ],
)
def test_parallel_train_callback(in_tmp, algo, tiny):
    # rl_zoo3's ParallelTrainCallback, named as a zoo user names it: the gradient steps run in a second thread on a
    # reloaded copy of the model, which must be the model's own class (rl_zoo3 2.9 reloaded a DiffRepSAC as a SAC)
    callback = "callback:'rl_zoo3.callbacks.ParallelTrainCallback'"  # 100 gradient steps per round
    main(
        ["train", "--algo", algo, "--env", "Pendulum-v1", "-f", "logs", "--seed", "0", "-n", "300", "-params", *tiny, callback]
    )
    model_class = {ALGO_NAME: DiffRepSAC, "diffrep_crossq": DiffRepCrossQ, "diffrep_td3": DiffRepTD3}[algo]
    model = model_class.load(in_tmp / "logs" / algo / "Pendulum-v1_1" / "Pendulum-v1.zip")  # saved from the trained copy
    assert type(model) is model_class and model._n_updates >= 100 and model._n_updates % 100 == 0
