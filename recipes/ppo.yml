# The PPO hyperparameters of every v2p-envs id, the one source for both trainers: the paper's
# table (recipes/README.md has the fidelity table). recipes/train.py reads the entry of its env id
# (then `x-train-py` below, then its command-line flags); rl-zoo3 reads the same entries. From the
# repository root (the callback is imported as recipes.sb3_extras):
#
#   python -m rl_zoo3.train --algo ppo --env V2P/PlaceOrange-XHand-v0 --gym-packages v2p_envs \
#       --conf-file recipes/ppo.yml [-n 2048]
#
# rl-zoo3 steps n_envs gymnasium envs in a DummyVecEnv (slower than recipes/train.py's batched
# env; keep n_envs small) and uses SB3's plain PPO, so the paper's bounds loss (1e-4 on the action
# mean) is the one value not applied there; recipes/train.py applies it. rl-zoo3 reads only the
# env-id keys, so the `x-` keys (anchors, and train.py's own settings) are invisible to it.

# recipes/train.py only: what rl-zoo3 has no key for, and where the batched env differs
x-train-py:
  n_envs: 64              # batched env: the paper's minibatch with 2 minibatches per epoch
  batch_size: 1024        # the paper's, capped at the rollout size n_steps x n_envs
  bounds_loss_coef: !!float 1.0e-4
  early_stop_horizon: 500
  warmup_fraction: 0.05   # residual warm-up: 5% of the run (rl-zoo3: the fixed warmup_steps)
  curriculum_start: 2.0   # termination thresholds start at 2x ...
  curriculum_fraction: 0.5  # ... and reach 1x after this fraction of the run
  checkpoint_every: 25    # PPO iterations
  keep_checkpoints: 3
  eval_every: 10          # PPO iterations between frame-0 evaluations (0: off)
  eval_robust_episodes: 5 # residual: robust episodes when the frame-0 one succeeds (best/ choice)

# shared by both stages
x-ppo-paper: &ppo_paper
  policy: MlpPolicy
  n_envs: 8
  n_timesteps: !!float 1e6
  normalize: "dict(norm_obs=True, norm_reward=True, clip_obs=10.0)"
  monitor_kwargs: "dict(info_keywords=('is_success',))"
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  learning_rate: !!float 5.0e-4
  n_steps: 32             # horizon per env
  batch_size: 256         # the paper's 1024, capped at the rollout size 32 x n_envs
  n_epochs: 5
  max_grad_norm: 1.0
  vf_coef: 4.0
  ent_coef: 0.0
  normalize_advantage: true

# base imitator: absolute actions, KL-adaptive learning rate
x-imitator: &imitator
  <<: *ppo_paper
  policy_kwargs: "dict(net_arch=dict(pi=[256, 512, 128, 64], vf=[256, 512, 128, 64]),
    activation_fn=nn.ELU, log_std_init=0.0)"
  callback:
    - recipes.sb3_extras.LearningRateCallback:
        schedule: adaptive
        learning_rate: !!float 5.0e-4
        kl_threshold: 0.008
        factor: 1.5
        min_lr: !!float 1.0e-6
        max_lr: !!float 1.0e-2

# residual policy on the reference replay (env default base): small initial std, warm-up + KL rule
x-residual: &residual
  <<: *ppo_paper
  policy_kwargs: "dict(net_arch=dict(pi=[256, 512, 128, 64], vf=[256, 512, 128, 64]),
    activation_fn=nn.ELU, log_std_init=-2.0)"
  callback:
    - recipes.sb3_extras.LearningRateCallback:
        schedule: warmup
        learning_rate: !!float 5.0e-4
        kl_threshold: 0.008
        factor: 1.5
        min_lr: !!float 1.0e-6
        max_lr: !!float 1.0e-2
        warmup_steps: 50000

# imitator ids
V2P/Imitate-XHand-v0: *imitator
V2P/Imitate-Allegro-v0: *imitator
V2P/Imitate-Inspire-v0: *imitator
V2P/Imitate-Shadow-v0: *imitator
V2P/Imitate-ArtiMano-v0: *imitator

# residual ids (one per task and hand)
V2P/StackBlocks-XHand-v0: *residual
V2P/PourCup-XHand-v0: *residual
V2P/PlaceOrange-XHand-v0: *residual
V2P/PourMug-XHand-v0: *residual
V2P/UseBrush-XHand-v0: *residual
V2P/Hammer-XHand-v0: *residual
V2P/UseToothbrush-XHand-v0: *residual
V2P/HoldMicrophone-XHand-v0: *residual
V2P/StackBlocks-Allegro-v0: *residual
V2P/PourCup-Allegro-v0: *residual
V2P/PlaceOrange-Allegro-v0: *residual
V2P/PourMug-Allegro-v0: *residual
V2P/UseBrush-Allegro-v0: *residual
V2P/Hammer-Allegro-v0: *residual
V2P/UseToothbrush-Allegro-v0: *residual
V2P/HoldMicrophone-Allegro-v0: *residual
V2P/StackBlocks-Inspire-v0: *residual
V2P/PourCup-Inspire-v0: *residual
V2P/PlaceOrange-Inspire-v0: *residual
V2P/PourMug-Inspire-v0: *residual
V2P/UseBrush-Inspire-v0: *residual
V2P/Hammer-Inspire-v0: *residual
V2P/UseToothbrush-Inspire-v0: *residual
V2P/HoldMicrophone-Inspire-v0: *residual
V2P/StackBlocks-Shadow-v0: *residual
V2P/PourCup-Shadow-v0: *residual
V2P/PlaceOrange-Shadow-v0: *residual
V2P/PourMug-Shadow-v0: *residual
V2P/UseBrush-Shadow-v0: *residual
V2P/Hammer-Shadow-v0: *residual
V2P/UseToothbrush-Shadow-v0: *residual
V2P/HoldMicrophone-Shadow-v0: *residual
V2P/StackBlocks-ArtiMano-v0: *residual
V2P/PourCup-ArtiMano-v0: *residual
V2P/PlaceOrange-ArtiMano-v0: *residual
V2P/PourMug-ArtiMano-v0: *residual
V2P/UseBrush-ArtiMano-v0: *residual
V2P/Hammer-ArtiMano-v0: *residual
V2P/UseToothbrush-ArtiMano-v0: *residual
V2P/HoldMicrophone-ArtiMano-v0: *residual
# the hand on a UR5e arm (residual on the arm-hand reference; action = arm joint targets + hand)
V2P/StackBlocks-UR5e-XHand-v0: *residual
V2P/PourCup-UR5e-XHand-v0: *residual
V2P/PlaceOrange-UR5e-XHand-v0: *residual
V2P/PourMug-UR5e-XHand-v0: *residual
V2P/UseBrush-UR5e-XHand-v0: *residual
V2P/Hammer-UR5e-XHand-v0: *residual
V2P/UseToothbrush-UR5e-XHand-v0: *residual
V2P/HoldMicrophone-UR5e-XHand-v0: *residual
