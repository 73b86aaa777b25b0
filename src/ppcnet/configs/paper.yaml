# The nominal simulation of the paper (section Simulations): a leader and six
# followers on the directed tree of Fig. simulation_graph, c_q = 0.01 for every
# node, theta_i = 10. Reported: 6934 post-initial transmissions over 30 s,
# smallest inter-event time 0.00660 s.
name: paper
horizon: 30.0
leader:
  trajectory: "sin(0.5*t)"
  threshold: 0.01
  bounds: [-1.0, 1.0]
  max_rate: 0.5
defaults:
  rho_inf: 0.08
  decay: 0.6
  gain: 1.0
  theta: 10.0
  threshold: 0.01
followers:
  - {id: 1, z0: 2.0, rho0: 2.5}
  - {id: 2, z0: -1.0, rho0: 1.5}
  - {id: 3, z0: 1.5, rho0: 1.0}
  - {id: 4, z0: -2.0, rho0: 4.5}
  - {id: 5, z0: 0.8, rho0: 2.3}
  - {id: 6, z0: -1.5, rho0: 1.0}
edges:
  - {from: 0, to: 1, weight: 1.0}
  - {from: 0, to: 2, weight: 1.0}
  - {from: 1, to: 3, weight: 1.0}
  - {from: 1, to: 4, weight: 1.0}
  - {from: 2, to: 5, weight: 1.0}
  - {from: 2, to: 6, weight: 1.0}
