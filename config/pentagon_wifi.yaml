# The 100 Hz real-time pentagon (pentagon_realtime.yaml) over a Wi-Fi-like link: every
# measurement and command is delayed 5 +- 1 ms (modelled: docs/multi_host.md), and the aware law
# declares a 20 ms loop-delay bound (2 periods), which lowers its gain cap so that its loop stays
# stable (docs/sampled_data_law.md "Delay"). A loop delayed by 2 periods lets the disturbance move
# an edge for 3 periods before any command acts, so the disturbance is a fifth of the paper's
# (pentagon_realtime has half): `scripts/check.py config/pentagon_wifi.yaml --rate 100
# --delay-ms 5 --jitter-ms 1 --loss-pct 2` says it is feasible. Run it over emulated hosts with
# `--mode realtime --hosts 3 --loss-pct 2`.
name: pentagon_wifi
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
performance: {mu: 0.12, mu_upper: 0.3, mu_lower: 0.3, rho0: 1.0, rho_inf: 0.1, a: 1.0, rc_rule: algorithm,
              delay_bound_ms: 20}
controller:
  law: ppc
  k: 0.3                                     # k_ij of eq. (u_single)
  conventional: {k: 0.3}
  robust_conventional: {k: 0.3, epsilon: 0.01, theta: 0.01, w: 1.5}
disturbance:
  scale: 0.2
  components:
    # delta_2 = [0.6 sin(1.2 pi t) - 0.3 sin(0.6 pi t), 0.5 sin(pi t)]
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: 0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 2, axis: x, wave: sin, amplitude: -0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 2, axis: y, wave: sin, amplitude: 0.5, omega_pi: 1.0}
    # delta_3 = [0.3 sin(0.6 pi t) - 0.6 sin(1.2 pi t), -0.5 sin(pi t)]
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: 0.3, omega_pi: 0.6}
    - {type: sinusoid, agent: 3, axis: x, wave: sin, amplitude: -0.6, omega_pi: 1.2}
    - {type: sinusoid, agent: 3, axis: y, wave: sin, amplitude: -0.5, omega_pi: 1.0}
simulation: {duration: 10.0, rate_hz: 100, method: sampled}
channel: {delay_ms: 5, jitter_ms: 1, seed: 1}
