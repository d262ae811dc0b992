"""Helpers shared by the test modules (``from tests.helpers import tiny_kwargs``): tiny networks, flattening."""

from pathlib import Path
from typing import Any

#: Tiny networks so that a few hundred steps take seconds on 2 CPU cores.
TINY_POLICY_KWARGS: dict[str, Any] = dict(
    net_arch=[32], psi_dim=16, psi_net_arch=[32], score_net_arch=[32], critic_net_arch=[32], rff_dim=16
)
TINY: dict[str, Any] = dict(learning_starts=100, batch_size=32, representation_updates=2, n_noise_levels=100)


def tiny_kwargs(**overrides: Any) -> dict[str, Any]:
    """DiffRepSAC keyword arguments with tiny networks; ``policy_kwargs`` entries are merged, not replaced."""
    kwargs: dict[str, Any] = {**TINY, "policy_kwargs": dict(TINY_POLICY_KWARGS)}
    kwargs["policy_kwargs"].update(overrides.pop("policy_kwargs", {}))
    kwargs.update(overrides)
    return kwargs


def flatten(obj: Any, prefix: str = "") -> dict[str, Any]:
    """Flatten nested dicts/lists (``get_parameters()``, optimizer state dicts) into ``{"a.b.0.": leaf}``."""
    if isinstance(obj, dict):
        return {key: leaf for name, value in obj.items() for key, leaf in flatten(value, f"{prefix}{name}.").items()}
    if isinstance(obj, list | tuple):
        return {key: leaf for i, value in enumerate(obj) for key, leaf in flatten(value, f"{prefix}{i}.").items()}
    return {prefix: obj}


def assert_her_round_trip(model: Any, make_env: Any, tmp_path: Any, steps: int = 40) -> Any:
    """
    Save a HER model and its buffer, load both on a new env, check the deterministic action on a reset observation
    and the buffer size, and train on.

    :param model: A trained model with a ``HerReplayBuffer``
    :param make_env: Builds a fresh env of the same kind
    :param tmp_path: Folder for the files
    :param steps: Env steps to train the loaded model for
    :return: The loaded model
    """
    import numpy as np

    obs, _ = make_env().reset(seed=1)
    batch = {key: value[None] for key, value in obs.items()}
    expected, _ = model.predict(batch, deterministic=True)
    model.save(tmp_path / "her.zip")
    model.save_replay_buffer(tmp_path / "her_buffer.pkl")
    loaded = type(model).load(tmp_path / "her.zip", env=make_env())
    np.testing.assert_array_equal(loaded.predict(batch, deterministic=True)[0], expected)
    loaded.load_replay_buffer(tmp_path / "her_buffer.pkl")
    assert loaded.replay_buffer.size() == model.replay_buffer.size()
    loaded.learn(steps, reset_num_timesteps=False)
    return loaded


def run_folder(root: Path, label: str, env_id: str = "Pendulum-v1") -> Path:
    """The one folder ``<root>/<env>/<label>@<digest8>`` (``root``: ``<out>/runs`` or a checkpoint root)."""
    [folder] = (root / env_id).glob(f"{label}@*")
    return folder
