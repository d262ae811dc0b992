"""A zoo hyperparameter module (``-conf sb3_diffrep_test_conf``) with tiny DiffRepSAC networks for the tests."""

hyperparams = {
    "default": dict(
        n_timesteps=200,
        policy="MlpPolicy",
        representation_updates=1,
        n_noise_levels=100,
        policy_kwargs=(
            "dict(net_arch=[16], psi_dim=8, psi_net_arch=[16], score_net_arch=[16], critic_net_arch=[16], rff_dim=8)"
        ),
    )
}
