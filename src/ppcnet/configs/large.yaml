# 24 followers: a binary tree rooted at the leader's two children, with
# extra directed links between siblings (written by hand from a rule:
# follower i hears its parent i//2, and odd i also hears i-1).
name: large
horizon: 10.0
leader:
  trajectory: "sin(0.5*t)"
  threshold: 0.01
  bounds: [-1.0, 1.0]
  max_rate: 0.5
defaults:
  rho_inf: 0.1
  decay: 0.6
  gain: 1.0
  theta: 10.0
  threshold: 0.01
followers:
  - {id: 1, z0: 1.49, rho0: 2.5}
  - {id: 2, z0: -0.38, rho0: 2.9}
  - {id: 3, z0: -1.39, rho0: 4.4}
  - {id: 4, z0: 0.74, rho0: 2.1}
  - {id: 5, z0: 1.2, rho0: 2.8}
  - {id: 6, z0: -1.05, rho0: 1.3}
  - {id: 7, z0: -0.93, rho0: 1.5}
  - {id: 8, z0: 1.29, rho0: 1.6}
  - {id: 9, z0: 0.6, rho0: 1.5}
  - {id: 10, z0: -1.44, rho0: 3.6}
  - {id: 11, z0: -0.22, rho0: 1.8}
  - {id: 12, z0: 1.5, rho0: 3.5}
  - {id: 13, z0: -0.16, rho0: 1.1}
  - {id: 14, z0: -1.46, rho0: 1.5}
  - {id: 15, z0: 0.54, rho0: 3.5}
  - {id: 16, z0: 1.32, rho0: 1.0}
  - {id: 17, z0: -0.88, rho0: 4.3}
  - {id: 18, z0: -1.09, rho0: 2.7}
  - {id: 19, z0: 1.16, rho0: 2.7}
  - {id: 20, z0: 0.79, rho0: 3.2}
  - {id: 21, z0: -1.36, rho0: 2.0}
  - {id: 22, z0: -0.44, rho0: 1.2}
  - {id: 23, z0: 1.48, rho0: 3.7}
  - {id: 24, z0: 0.06, rho0: 2.4}
edges:
  - {from: 0, to: 1, weight: 1.0}
  - {from: 1, to: 2, weight: 1.0}
  - {from: 1, to: 3, weight: 1.0}
  - {from: 2, to: 3, weight: 0.5}
  - {from: 2, to: 4, weight: 1.0}
  - {from: 2, to: 5, weight: 1.0}
  - {from: 4, to: 5, weight: 0.5}
  - {from: 3, to: 6, weight: 1.0}
  - {from: 3, to: 7, weight: 1.0}
  - {from: 6, to: 7, weight: 0.5}
  - {from: 4, to: 8, weight: 1.0}
  - {from: 4, to: 9, weight: 1.0}
  - {from: 8, to: 9, weight: 0.5}
  - {from: 5, to: 10, weight: 1.0}
  - {from: 5, to: 11, weight: 1.0}
  - {from: 10, to: 11, weight: 0.5}
  - {from: 6, to: 12, weight: 1.0}
  - {from: 6, to: 13, weight: 1.0}
  - {from: 12, to: 13, weight: 0.5}
  - {from: 7, to: 14, weight: 1.0}
  - {from: 7, to: 15, weight: 1.0}
  - {from: 14, to: 15, weight: 0.5}
  - {from: 8, to: 16, weight: 1.0}
  - {from: 8, to: 17, weight: 1.0}
  - {from: 16, to: 17, weight: 0.5}
  - {from: 9, to: 18, weight: 1.0}
  - {from: 9, to: 19, weight: 1.0}
  - {from: 18, to: 19, weight: 0.5}
  - {from: 10, to: 20, weight: 1.0}
  - {from: 10, to: 21, weight: 1.0}
  - {from: 20, to: 21, weight: 0.5}
  - {from: 11, to: 22, weight: 1.0}
  - {from: 11, to: 23, weight: 1.0}
  - {from: 22, to: 23, weight: 0.5}
  - {from: 12, to: 24, weight: 1.0}
