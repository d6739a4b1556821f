# Recipe variants for recipes/tables.py: a name -> the train.py flags it adds to ppo.yml's
# recipe. Every cell of a table trains one (env id, reference variant, recipe variant) with the
# same budget and seed. Measured results: recipes/README.md ("Residual learning: what was tried").

# ppo.yml as it is: the paper's table (residual 0.1 on every actuator, warm-up then KL rule,
# log std -2)
paper: []

# per-group residual: centimetres at the wrist, a grip's worth at the fingers; constant lr
# (the KL rule with a small std drove the rate to ~3e-5 within 100k steps)
grouped:
  - --residual-scale
  - wrist_pos=0.03,wrist_rot=0.1,fingers=0.4
  - --lr-schedule
  - constant
  - --learning-rate
  - "3e-4"

# grouped, and half the training resets at frame 0 (the evaluated start) instead of RSI
grouped_frame0:
  - --residual-scale
  - wrist_pos=0.03,wrist_rot=0.1,fingers=0.4
  - --lr-schedule
  - constant
  - --learning-rate
  - "3e-4"
  - --env-option
  - frame0_fraction=0.5

# grouped, and the object assist for the first half of the run: a spring-damper pulls the
# object to its reference pose with a weight falling 1 -> 0 over 500k env steps (training
# episodes only; evaluation is never assisted)
grouped_assist:
  - --residual-scale
  - wrist_pos=0.03,wrist_rot=0.1,fingers=0.4
  - --lr-schedule
  - constant
  - --learning-rate
  - "3e-4"
  - --env-option
  - assist_steps=500000
