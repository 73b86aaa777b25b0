# A constant leader (vbar_0 = 0, so tau_0 = inf and the leader never
# retransmits); the followers converge to z_0 = 0.5 through a chain.
name: constant_leader
horizon: 15.0
leader:
  trajectory: "0.5"
  threshold: 0.01
defaults:
  rho_inf: 0.05
  decay: 0.7
  gain: 1.0
  theta: 10.0
  threshold: 0.01
followers:
  - {id: 1, z0: -1.0, rho0: 2.0}
  - {id: 2, z0: 1.5, rho0: 3.0}
  - {id: 3, z0: 0.0, rho0: 2.0}
edges:
  - {from: 0, to: 1}
  - {from: 1, to: 2}
  - {from: 2, to: 3}
  - {from: 0, to: 3, weight: 0.5}
