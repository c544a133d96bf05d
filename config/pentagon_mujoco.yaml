# Paper §6.2's pentagon on MuJoCo physics: each agent a holonomic body (slide joints with
# velocity actuators) under its velocity command, the paper's disturbance as an external force
# (docs/robots.md). Sampled at 1 kHz: the ROS system's offline twin on this plant.
name: pentagon_mujoco
dimension: 2
agents:
  - {id: 1, initial: [-0.8049, 0.6951]}
  - {id: 2, initial: [-1.3941, -0.1340]}
  - {id: 3, initial: [-0.4940, -0.7153]}
  - {id: 4, initial: [1.5028, 0.1060]}
  - {id: 5, initial: [1.8808, 1.2388]}
radii: {safety: 0.2, sensing: 5.0}          # r_si, r_ci (as §6.1)
# d12 = d23 = d34 = d45 (= d15) = sqrt(2(1 - cos(2 pi/5))), d13 = d14 = sqrt(2(1 + cos(pi/5))):
# the regular pentagon inscribed in the unit circle, agents in id order.
target: {regular_polygon: {circumradius: 1.0}}
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 3], [3, 4], [4, 5]]
performance: {mu: 0.12, mu_upper: 0.3, mu_lower: 0.3, rho0: 1.0, rho_inf: 0.03, a: 1.0, rc_rule: algorithm}
controller:
  law: ppc
  k: 0.3                                     # k_ij of eq. (u_single)
  conventional: {k: 0.3}
  robust_conventional: {k: 0.3, epsilon: 0.01, theta: 0.01, w: 1.5}
disturbance:
  scale: 1.0
  components:
    # delta_2 = [0.6 sin(1.2 pi t) - 0.3 sin(0.6 pi t), 0.5 sin(pi t)]
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: 0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: -0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 2, axis: y, wave: sin, amplitude: 0.5, omega_pi: 1.0}
    # delta_3 = [0.3 sin(0.6 pi t) - 0.6 sin(1.2 pi t), -0.5 sin(pi t)]
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: 0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: -0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 3, axis: y, wave: sin, amplitude: -0.5, omega_pi: 1.0}
simulation: {duration: 20.0, rate_hz: 1000, method: sampled}
plant: mujoco
mujoco:                                     # the holonomic base (config/README.md "mujoco"; these are the defaults)
  timestep: 0.0005                          # s: 2 physics steps per 1 ms control period
  mass: 1.0                                 # kg
  gain: 100.0                               # velocity actuator kv, N s/m: a 10 ms lag
  force_limit: 500.0                        # N per axis
  damping: 0.0                              # N s/m
  # disturbance_gain: null                  # F_i = (gain + damping) delta_i(t): in steady state the body drifts at delta_i
