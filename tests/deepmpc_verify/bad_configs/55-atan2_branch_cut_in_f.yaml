# expect: system.f[1]: atan2(roll_rate, -1 - roll_angle**2): its branch cut
# atan2 jumps by 2 pi across roll_rate = 0 here: f is not continuous on X, so no Lipschitz bound (issue 10, item 5).
name: wing rock, state-dependent control effectiveness
seed: 0
system:
  dt: 0.05
  states:
  - roll_angle
  - roll_rate
  inputs:
  - aileron
  f:
  - roll_angle + 0.05*roll_rate
  - roll_rate + 0.01*(atan2(roll_rate, -1 - roll_angle**2) - pi)
  g:
  - - '0'
  - - 0.05*(1 - 0.8*roll_angle**2)
constraints:
  x_min:
  - -pi/6
  - -pi/3
  x_max:
  - pi/6
  - pi/3
  u_max: pi/4
uncertainty:
  bound: auto
  model:
    kind: wing_rock_paper
    V0:
    - 0.8
    - 0.2314
    - 0.6918
    - -0.6245
    - 0.0095
    - 0.0214
    amplitude: 4
    switch_period: 50
    noise_bound: 0.1523
    saturation: 0.1523/5
mpc:
  horizon: 20
  Q:
  - - 1
    - 0
  - - 0
    - 1
  R:
  - - 1
  governor:
    horizon: 80
  tightening: rpi
  disturbance_set: matched
adaptive:
  theta: 0.5
  W_bar:
  - 0.25
network:
  layers:
  - 2
  - 5
  - 5
  - 3
  activations:
  - relu
  - relu
  - tanh
  shallow_layers:
  - 2
  - 3
  buffer:
    p_max: 100
    p0: 50
    selection: svd
  retrain_every: 50
  training_delay: 10
simulation:
  x0:
  - pi/30
  - pi/12
  steps: 400
  controllers:
  - tube
  - shallow
  - deep
monte_carlo:
  runs: 10
