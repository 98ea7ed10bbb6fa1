# expect: adaptive.W_bar[0]: 1e-100 lies outside
# Below 2^-300 the projection's rounding margin is not proven.
adaptive:
  W_bar:
  - 1.0e-100
  theta: 0.5
constraints:
  u_max: pi/4
  x_max:
  - pi/6
  - pi/3
  x_min:
  - -pi/6
  - -pi/3
monte_carlo:
  runs: 20
mpc:
  Q:
  - - 1
    - 0
  - - 0
    - 1
  R:
  - - 1
  disturbance_set: matched
  governor:
    horizon: 80
  horizon: 20
  terminal: dare
  tightening: rpi
name: wing rock (paper, Sec. 4)
network:
  activations:
  - relu
  - relu
  - tanh
  buffer:
    p0: 50
    p_max: 100
    selection: svd
  layers:
  - 2
  - 5
  - 5
  - 3
  lr: 0.01
  momentum: 0.9
  retrain_every: 50
  shallow_layers:
  - 2
  - 3
  training_delay: 10
seed: 0
simulation:
  controllers:
  - tube
  - shallow
  - deep
  - deep_frozen
  steps: 400
  x0:
  - pi/30
  - pi/12
system:
  A:
  - - 1
    - 0.05
  - - 0
    - 1
  B:
  - - 0
  - - 0.05
  dt: 0.05
  inputs:
  - aileron
  states:
  - roll_angle
  - roll_rate
uncertainty:
  bound: auto
  model:
    V0:
    - 0.8
    - 0.2314
    - 0.6918
    - -0.6245
    - 0.0095
    - 0.0214
    amplitude: 4
    kind: wing_rock_paper
    noise_bound: 0.1523
    saturation: 0.1523/5
    switch_period: 50
