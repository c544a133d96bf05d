# Paper §6.2's pentagon on MuJoCo differential drives (TurtleBot3 burger's wheels: radius
# 0.033 m, separation 0.16 m; no speed limits), each moved through its point
# xi_i = p_i + d (cos theta_i, sin theta_i) by wheel speeds from the twist, the paper's disturbance
# as a gentle external force (docs/robots.md). Sampled at 1 kHz.
name: pentagon_unicycle_mujoco
dimension: 2
agents:
  - {id: 1, initial: [-0.8049, 0.6951]}
  - {id: 2, initial: [-1.3941, -0.1340]}
  - {id: 3, initial: [-0.4940, -0.7153]}
  - {id: 4, initial: [1.5028, 0.1060]}
  - {id: 5, initial: [1.8808, 1.2388]}
radii: {safety: 0.2, sensing: 5.0}
target: {regular_polygon: {circumradius: 1.0}}
edges: [[1, 2], [1, 3], [1, 4], [1, 5], [2, 3], [3, 4], [4, 5]]
robot:
  model: unicycle
  heading_seed: 1                           # each theta_i(0) uniform in [-pi, pi)
performance: {mu: 0.12, mu_upper: 0.3, mu_lower: 0.3, rho0: 1.0, rho_inf: 0.03, a: 1.0, rc_rule: algorithm}
controller:
  law: ppc
  k: 0.3
  conventional: {k: 0.3}
  robust_conventional: {k: 0.3, epsilon: 0.01, theta: 0.01, w: 1.5}
disturbance:
  scale: 1.0
  components:
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: 0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: -0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 2, axis: y, wave: sin, amplitude: 0.5, omega_pi: 1.0}
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: 0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: -0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 3, axis: y, wave: sin, amplitude: -0.5, omega_pi: 1.0}
simulation: {duration: 20.0, rate_hz: 1000, method: sampled}
plant: mujoco
mujoco:                                     # the differential drive (config/README.md "mujoco")
  timestep: 0.0005                          # s
  chassis_mass: 1.0                         # kg
  wheel_mass: 0.05                          # kg each
  wheel_armature: 0.0                       # each motor's rotor inertia, kg m^2
  wheel_gain: 0.1                           # wheel velocity actuator kv, N m s/rad
  torque_limit: 1.5                         # N m each wheel
  friction: 1.0                             # wheel-ground sliding friction
  # The default disturbance_gain (2 wheel_gain / r^2 = 184 N s/m) makes the force exact along the
  # heading, and at x1 pushes with up to 125 N against the wheels' 10.8 N of friction: the robots
  # slide away. 5 N s/m is a push of at most 3.4 N at x1, which the wheels hold.
  disturbance_gain: 5.0
