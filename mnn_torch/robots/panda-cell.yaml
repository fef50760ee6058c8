# A work cell around the shipped Panda (base frame: panda_link0, z up, x forward), the scene of
# `mnn bench --collision` (docs/collision.md): the table the arm stands on, a crate on it in
# front of the arm and a wall behind it. URDF conventions: metres, rpy in rad, box sizes full.
obstacles:
  - box: {size: [1.6, 1.6, 0.05], xyz: [0.3, 0.0, -0.025]}
    name: table
  - box: {size: [0.2, 0.3, 0.3], xyz: [0.55, 0.25, 0.15]}
    name: crate
  - box: {size: [0.05, 1.6, 1.2], xyz: [-0.4, 0.0, 0.6]}
    name: wall
