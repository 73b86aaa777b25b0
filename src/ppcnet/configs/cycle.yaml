# A directed graph with cycles among the followers (1 -> 2 -> 3 -> 1 and
# 2 -> 3 -> 4 -> 2) and weights other than 1; only follower 1 hears the leader.
name: cycle
horizon: 20.0
leader:
  trajectory: "0.8*sin(0.4*t) + 0.3*cos(0.9*t)"
  threshold: 0.01
defaults:
  rho_inf: 0.1
  decay: 0.5
  gain: 1.0
  theta: 8.0
  threshold: 0.01
followers:
  - {id: 1, z0: 1.5, rho0: 3.0}
  - {id: 2, z0: -1.0, rho0: 4.0}
  - {id: 3, z0: 0.5, rho0: 4.5}
  - {id: 4, z0: -1.5, rho0: 4.5}
edges:
  - {from: 0, to: 1, weight: 1.5}
  - {from: 1, to: 2, weight: 0.7}
  - {from: 2, to: 3, weight: 1.3}
  - {from: 3, to: 1, weight: 0.5}
  - {from: 3, to: 4, weight: 2.0}
  - {from: 4, to: 2, weight: 0.8}
