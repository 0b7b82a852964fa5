"""Networks of McARL (paper Sec. "Policy Architecture", hyperparameter Table (c)).

Public API::

    from mcarl.networks import NetworkConfig, make_networks, INPUT_SETS
    nets = make_networks(NetworkConfig(input_set="state+morph"), obs_example, action_size=12)
    params = nets.init(key)                       # {"policy": {...}, "adapt": {...}}
    mu, log_std = nets.actor(params, nobs)        # teacher path (privileged latent e_t)
    v = nets.critic(params, nobs)
    mu = nets.student_actor(params, nobs)         # student path (adaptation latent l_t)
    act = nets.make_deploy_policy(params, normaliser)   # obs dict (no privileged) -> action

See ``modules.py`` for the math, ``normalizer.py`` for the running observation normaliser.
"""
from mcarl.networks.modules import (  # noqa: F401
    INPUT_SETS,
    MLP,
    ActorCriticNetworks,
    AdaptationModule,
    EnvFactorEncoder,
    MorphEncoder,
    NetworkConfig,
    diag_gaussian_entropy,
    diag_gaussian_kl,
    diag_gaussian_log_prob,
    make_networks,
)
from mcarl.networks.normalizer import (  # noqa: F401
    Normalizer,
    normalize,
    normalizer_init,
    normalizer_update,
)
