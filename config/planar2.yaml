# A planar two-link arm with uniform rods, for closed-form checks (textbook D, C, G; e.g. Spong,
# Hutchinson & Vidyasagar, Robot Modeling and Control, §7.4). Standard DH; link frames sit at the far
# end of each rod, so each COM is at x = -l/2 in its frame. Rod inertia about its COM: m l²/12.
name: planar2
description: planar 2-link arm, l1 = 1.0 m, l2 = 0.8 m, m1 = 2 kg, m2 = 1.5 kg, gravity along -y0
dh_convention: standard
gravity: [0.0, -9.81, 0.0]
joints:
  - name: shoulder
    type: revolute
    a: 1.0
    alpha: 0.0
    d: 0.0
    theta: 0.0
    link:
      name: upper_arm
      mass: 2.0
      com: [-0.5, 0.0, 0.0]
      inertia: [0.0, 0.16666666666666666, 0.16666666666666666]   # m l²/12 = 2·1/12
  - name: elbow
    type: revolute
    a: 0.8
    alpha: 0.0
    d: 0.0
    theta: 0.0
    link:
      name: forearm
      mass: 1.5
      com: [-0.4, 0.0, 0.0]
      inertia: [0.0, 0.08, 0.08]                                # 1.5·0.64/12
