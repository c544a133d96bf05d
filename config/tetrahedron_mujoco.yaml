# Paper §6.1's tetrahedron on MuJoCo physics: four holonomic bodies in 3D (slide joints along
# x, y, z with velocity actuators, no gravity: a quadrotor's thrust carries its weight), the
# paper's disturbance as an external force (docs/robots.md). Sampled at 1 kHz.
name: tetrahedron_mujoco
dimension: 3
agents:
  - {id: 1, initial: [2.0610, 1.9605, 3.8940]}
  - {id: 2, initial: [0.3424, 0.3424, 0.3424]}
  - {id: 3, initial: [2.9121, 1.4121, 1.4121]}
  - {id: 4, initial: [0.8137, 1.3627, 0.0637]}
radii: {safety: 0.2, sensing: 5.0}
target:
  distances: {"1-2": 2.5, "1-3": 2.5, "1-4": 2.5, "2-3": 1.5, "2-4": 1.5, "3-4": 1.5}
edges: [[1, 2], [1, 3], [1, 4], [2, 3], [2, 4], [3, 4]]
performance: {mu: 0.12, mu_upper: 0.3, mu_lower: 0.3, rho0: 1.0, rho_inf: 0.03, a: 0.6, rc_rule: algorithm}
controller:
  law: ppc
  k: 0.1
  conventional: {k: 0.1}
  robust_conventional: {k: 0.1, epsilon: 0.01, theta: 0.01, w: 1.5}
disturbance:
  scale: 1.0
  components:
    # delta_1 = [0.4 sin(0.8 pi t) + 0.25 cos(2 pi t), 0.5 cos(pi t), 0.4 sin(2 pi t) + 0.2 cos(1.2 pi t)]
    - {type: sinusoid, agent: 1, axis: x, wave: sin, amplitude: 0.4, omega_pi: 0.8}
    - {type: sinusoid, agent: 1, axis: x, wave: cos, amplitude: 0.25, omega_pi: 2.0}
    - {type: sinusoid, agent: 1, axis: y, wave: cos, amplitude: 0.5, omega_pi: 1.0}
    - {type: sinusoid, agent: 1, axis: z, wave: sin, amplitude: 0.4, omega_pi: 2.0}
    - {type: sinusoid, agent: 1, axis: z, wave: cos, amplitude: 0.2, omega_pi: 1.2}
    # delta_2 = [0.8 sin(1.2 pi t) + 0.3 cos(0.5 pi t), 0.4 sin(0.8 pi t) + 0.25 cos(2 pi t),
    #            0.35 sin(0.6 pi t) + 0.6 cos(1.2 pi t)]
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: 0.8, omega_pi: 1.2}
    - {type: sinusoid, agent: 2, axis: x, wave: cos, amplitude: 0.3, omega_pi: 0.5}
    - {type: sinusoid, agent: 2, axis: y, wave: sin, amplitude: 0.4, omega_pi: 0.8}
    - {type: sinusoid, agent: 2, axis: y, wave: cos, amplitude: 0.25, omega_pi: 2.0}
    - {type: sinusoid, agent: 2, axis: z, wave: sin, amplitude: 0.35, omega_pi: 0.6}
    - {type: sinusoid, agent: 2, axis: z, wave: cos, amplitude: 0.6, omega_pi: 1.2}
    # delta_3 = [0.2 sin(1.2 pi t) + 0.4 cos(0.5 pi t), 0.2 sin(1.2 pi t), 0.5 sin(1.5 pi t) + 0.4 cos(2 pi t)]
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: 0.2, omega_pi: 1.2}
    - {type: sinusoid, agent: 3, axis: x, wave: cos, amplitude: 0.4, omega_pi: 0.5}
    - {type: sinusoid, agent: 3, axis: y, wave: sin, amplitude: 0.2, omega_pi: 1.2}
    - {type: sinusoid, agent: 3, axis: z, wave: sin, amplitude: 0.5, omega_pi: 1.5}
    - {type: sinusoid, agent: 3, axis: z, wave: cos, amplitude: 0.4, omega_pi: 2.0}
    # delta_4 = [0.35 sin(0.6 pi t) + 0.6 cos(1.2 pi t), 0.4 sin(0.8 pi t) + 0.25 cos(2 pi t),
    #            0.5 sin(0.8 pi t) + 0.7 cos(pi t)]
    - {type: sinusoid, agent: 4, axis: x, wave: sin, amplitude: 0.35, omega_pi: 0.6}
    - {type: sinusoid, agent: 4, axis: x, wave: cos, amplitude: 0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 4, axis: y, wave: sin, amplitude: 0.4, omega_pi: 0.8}
    - {type: sinusoid, agent: 4, axis: y, wave: cos, amplitude: 0.25, omega_pi: 2.0}
    - {type: sinusoid, agent: 4, axis: z, wave: sin, amplitude: 0.5, omega_pi: 0.8}
    - {type: sinusoid, agent: 4, axis: z, wave: cos, amplitude: 0.7, omega_pi: 1.0}
simulation: {duration: 10.0, rate_hz: 1000, method: sampled}
plant: mujoco
mujoco:                                     # the holonomic base (config/README.md "mujoco"; these are the defaults)
  timestep: 0.0005                          # s: 2 physics steps per 1 ms control period
  mass: 1.0                                 # kg
  gain: 100.0                               # velocity actuator kv, N s/m: a 10 ms lag
  force_limit: 500.0                        # N per axis
  damping: 0.0                              # N s/m
  # disturbance_gain: null                  # F_i = (gain + damping) delta_i(t): in steady state the body drifts at delta_i
