# Follower 2's threshold exceeds D = 3 (Remark: c_q > D suppresses every
# post-initial transmission), so follower 3 runs on 2's t = 0 sample forever.
name: silent
horizon: 20.0
leader:
  trajectory: "0.5*sin(0.5*t)"
  threshold: 0.01
  bounds: [-0.5, 0.5]
  max_rate: 0.25
defaults:
  rho_inf: 0.1
  decay: 0.6
  gain: 1.0
  theta: 10.0
  threshold: 0.01
followers:
  - {id: 1, z0: 1.0, rho0: 1.5}
  - {id: 2, z0: -1.5, rho0: 2.0, threshold: 5.0}
  - {id: 3, z0: 0.0, rho0: 3.0}
edges:
  - {from: 0, to: 1}
  - {from: 0, to: 2}
  - {from: 1, to: 3}
  - {from: 2, to: 3}
