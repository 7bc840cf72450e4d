# PUMA 560, as the report takes it (Zomaya & Morris 1988, ref. [37]):
#   Armstrong, Khatib & Burdick (1986), "The Explicit Dynamic Model and Inertial Parameters of the
#   PUMA 560 Arm", modified DH (Craig). Values as transcribed in shared/reference/arm_parameters.md
#   ("AKB" below). Units: m, kg, kg·m²; inertias about the link COM in the link frame, products zero.
#
# Problems found in the transcription, and how this file resolves them:
# - Link 1: AKB give only Izz = 0.35 (and no mass). Joint 1 turns about z1 only, so Ixx and Iyy of
#   link 1 never enter any torque; they are set to Izz/2 = 0.175 so that the tensor is a physical body
#   (Ixx + Iyy >= Izz). Mass 0 and COM 0 as given (AKB do not give them either; they do not matter
#   for the same reason, since link 1's origin lies on joint 1's axis).
# - Motor (link-side) inertias 1.14, 4.71, 0.827, 0.2, 0.179, 0.193 (AKB) are NOT included: the
#   report does not say whether it used them, and they are not rigid-body dynamics of the links.
# - The report's own link-6 pseudo-inertia (section 4.2) does not follow from these values by Paul's
#   definition; this file keeps AKB's values, from which J6 follows by the report's formula.
name: puma560
description: Unimation PUMA 560, Armstrong-Khatib-Burdick 1986 parameters, modified DH
dh_convention: modified
gravity: [0.0, 0.0, -9.81]                   # z0 up
joints:
  - name: joint_1
    type: revolute
    alpha: 0.0                                # AKB: alpha_0 = 0
    a: 0.0                                    # AKB: a_0 = 0
    d: 0.0                                    # AKB: d_1 = 0
    theta: 0.0
    link:
      name: link_1
      mass: 0.0                               # AKB: not given (see header)
      com: [0.0, 0.0, 0.0]                    # AKB: not given
      inertia: [0.175, 0.175, 0.35]           # AKB: Izz = 0.35; Ixx = Iyy = Izz/2 (see header)
  - name: joint_2
    type: revolute
    alpha: -1.5707963267948966                # AKB: alpha_1 = -pi/2
    a: 0.0                                    # AKB: a_1 = 0
    d: 0.2435                                 # AKB: d_2 = 0.2435
    theta: 0.0
    link:
      name: link_2
      mass: 17.4                              # AKB
      com: [0.068, 0.006, -0.016]             # AKB
      inertia: [0.130, 0.524, 0.539]          # AKB
  - name: joint_3
    type: revolute
    alpha: 0.0                                # AKB: alpha_2 = 0
    a: 0.4318                                 # AKB: a_2 = 0.4318
    d: -0.0934                                # AKB: d_3 = -0.0934
    theta: 0.0
    link:
      name: link_3
      mass: 4.8                               # AKB
      com: [0.0, -0.070, 0.014]               # AKB
      inertia: [0.066, 0.0125, 0.066]         # AKB
  - name: joint_4
    type: revolute
    alpha: 1.5707963267948966                 # AKB: alpha_3 = pi/2
    a: -0.0203                                # AKB: a_3 = -0.0203
    d: 0.4331                                 # AKB: d_4 = 0.4331
    theta: 0.0
    link:
      name: link_4
      mass: 0.82                              # AKB
      com: [0.0, 0.0, -0.019]                 # AKB
      inertia: [1.8e-3, 1.8e-3, 1.3e-3]       # AKB
  - name: joint_5
    type: revolute
    alpha: -1.5707963267948966                # AKB: alpha_4 = -pi/2
    a: 0.0
    d: 0.0
    theta: 0.0
    link:
      name: link_5
      mass: 0.34                              # AKB
      com: [0.0, 0.0, 0.0]                    # AKB
      inertia: [0.3e-3, 0.3e-3, 0.4e-3]       # AKB
  - name: joint_6
    type: revolute
    alpha: 1.5707963267948966                 # AKB: alpha_5 = pi/2
    a: 0.0
    d: 0.0
    theta: 0.0
    link:
      name: link_6
      mass: 0.09                              # AKB
      com: [0.0, 0.0, 0.032]                  # AKB
      inertia: [0.15e-3, 0.15e-3, 0.04e-3]    # AKB
