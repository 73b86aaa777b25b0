# Heterogeneous followers: every follower has its own threshold, gain, decay,
# theta and steady-state width; the leader broadcasts coarser than most.
name: hetero
horizon: 20.0
leader:
  trajectory: "sin(0.5*t)"
  threshold: 0.02
  bounds: [-1.0, 1.0]
  max_rate: 0.5
followers:
  - {id: 1, z0: 1.0, rho0: 1.5, rho_inf: 0.1, decay: 0.8, gain: 2.0, theta: 5.0, threshold: 0.005}
  - {id: 2, z0: -0.5, rho0: 1.5, rho_inf: 0.2, decay: 0.4, gain: 0.5, theta: 20.0, threshold: 0.03}
  - {id: 3, z0: 2.0, rho0: 3.5, rho_inf: 0.15, decay: 1.0, gain: 3.0, theta: 10.0, threshold: 0.01}
  - {id: 4, z0: -1.0, rho0: 4.0, rho_inf: 0.12, decay: 0.6, gain: 1.5, theta: 2.0, threshold: 0.02}
edges:
  - {from: 0, to: 1, weight: 1.0}
  - {from: 0, to: 2, weight: 2.0}
  - {from: 1, to: 3, weight: 0.5}
  - {from: 2, to: 3, weight: 1.0}
  - {from: 1, to: 4, weight: 1.0}
  - {from: 3, to: 4, weight: 0.5}
