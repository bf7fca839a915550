# rl_zoo3 hyperparameters for residual PPO on the G1 loco-manipulation env, the recipe of
# scripts/train_residual.py --algo ppo (g1_locomanip_env/training.py) in rl_zoo3's format:
#
#   python -m rl_zoo3.train --algo ppo --env G1LocoManip-v0 --gym-packages g1_locomanip_env \
#       --conf-file scripts/rl_zoo3_ppo.yml [-n TIMESTEPS] [-f logs/]
#
# rl_zoo3 is not a dependency of the project: pip install rl_zoo3 (it takes the installed stable-baselines3).
# What train_residual.py does and this file cannot: a zero-initialised last layer of the action mean (here the
# policy starts near the expert through log_std_init only; with gSDE that is the noise weights' log-std, -4 - ln 5:
# training.SDE_FEATURE_NORM), the hand channels' own initial std, the action mean's gain per channel
# (train_residual.py --mean-gain std: g1_locomanip_env.sb3_residual; this file's MlpPolicy is --mean-gain unit), the critic
# warm-up (the actor frozen for the first 16,384 steps), random scene seeds per episode (here the env's default
# reset seeds), a wall-clock limit, the seeded evaluation callback and the training curve.
G1LocoManip-v0:
  n_envs: 2
  n_timesteps: !!float 2e5
  policy: 'MlpPolicy'
  normalize: "{'norm_obs': True, 'norm_reward': True, 'clip_obs': 10.0, 'gamma': 0.999}"
  n_steps: 1024
  batch_size: 256
  n_epochs: 10
  learning_rate: !!float 2e-4
  gamma: 0.999
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.0
  vf_coef: 0.5
  max_grad_norm: 0.5
  target_kl: 0.15
  use_sde: True
  sde_sample_freq: 100
  policy_kwargs: "dict(net_arch=dict(pi=[64, 64], vf=[64, 64]), log_std_init=-5.61, ortho_init=True, activation_fn=nn.Tanh)"
