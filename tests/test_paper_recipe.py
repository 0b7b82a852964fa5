"""The `paper` scale's own recipe, exercised: every setting of ``config.make("p3", "paper")``
(Table 1 morphology ranges, the paper's env-factor ranges, the paper's network sizes, HACL over
its 4000 bins, per-minibatch adaptive-KL lr from 1e-3, free learned std, no gait clock, plain
teacher-student training, critic gradients into the encoders as walk-these-ways) except the
size: 16 envs instead of 4096 and 4 iterations. It must train without NaN, keep the KL near
its target (the adaptive schedule's job) and move the lr by the rule."""
import numpy as np

from mcarl import config as mcfg
from mcarl import run


def test_paper_recipe_trains_at_tiny_size(tmp_path):
    c = mcfg.make("p3", "paper")
    # the paper recipe's structural choices, as the config states them
    assert c.ppo.lr_schedule == "adaptive" and c.ppo.max_std == ()
    assert c.ppo.student_rollout_frac == 0.0 and c.ppo.hparams.latent_reg_coef == 0.0
    assert c.network.critic_encoder_grad and c.network.actor_hidden == (512, 256, 128)
    assert c.env.morph_preset == "paper" and c.curriculum.kind == "hacl"
    assert c.env.gait.frequency == 0.0
    c.ppo.num_envs = 16
    c.total_env_steps = 16 * c.ppo.rollout_length * 4
    c.run.checkpoint_every = 4
    c.run.log_every = 1
    out = run.train(c, str(tmp_path), progress=False)
    hist = out["history"]
    assert len(hist) == 4
    for h in hist:
        for k in ("loss", "kl", "value_loss", "entropy", "learning_rate", "action_std"):
            assert np.all(np.isfinite(h[k])), (k, h[k])
    kl = np.array([float(np.squeeze(h["kl"])) for h in hist])
    lr = np.array([float(np.squeeze(h["learning_rate"])) for h in hist])
    # adaptive-KL: the lr leaves its 1e-3 start by factors of 1.5 and, once it has adapted
    # (the first iteration at lr 1e-3 measured KL 0.14), the mean KL per iteration stays
    # within a few times the 0.01 target (measured 0.012-0.017)
    assert np.all(kl[1:] < 0.05), kl
    assert np.any(np.abs(lr - 1e-3) > 1e-6), lr
    # free std: starts at 1 (rsl_rl init_noise_std), learned, not capped
    std = np.array([float(np.squeeze(h["action_std"])) for h in hist])
    assert np.all(np.abs(std - 1.0) < 0.1) and np.any(std != 1.0), std
