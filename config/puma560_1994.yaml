# PUMA 560 after Corke & Armstrong-Hélouvry (1994), "A search for consensus among model parameters
# reported for the PUMA 560 robot" (ICRA 1994), standard DH, as transcribed for Corke's Robotics
# Toolbox and quoted in shared/reference/arm_parameters.md ("C&AH" below). Units: m, kg, kg·m²;
# inertias about the link COM in the link frame, products of inertia zero. Not the report's source
# (that is config/puma560.yaml); one of the readings ledyn_paper_tables --variants compares.
#
# Problems found in the transcription, and how this file resolves them:
# - Link 1: only Iyy = 0.35 is given (the axis of joint 1 in this frame). Joint 1 turns about that
#   axis only, so Ixx and Izz never enter any torque; they are set to Iyy/2 = 0.175 so that the
#   tensor is a physical body, as in config/puma560.yaml.
# - Link 3: (0.066, 0.086, 0.0125) breaks Ixx + Izz >= Iyy (0.086 > 0.0785); Iyy is taken as
#   0.0785 = Ixx + Izz, the nearest physical tensor.
# - Joint offsets are 0, as in the Robotics Toolbox; the joint zero is the Toolbox's.
name: puma560_1994
description: Unimation PUMA 560, Corke & Armstrong-Helouvry 1994 consensus parameters, standard DH
dh_convention: standard
gravity: [0.0, 0.0, -9.81]                   # z0 up
joints:
  - name: joint_1
    type: revolute
    d: 0.6718                                 # C&AH (pedestal)
    a: 0.0
    alpha: 1.5707963267948966                 # C&AH: pi/2
    theta: 0.0
    link:
      name: link_1
      mass: 0.0                               # C&AH
      com: [0.0, 0.0, 0.0]                    # C&AH
      inertia: [0.175, 0.35, 0.175]           # C&AH: Iyy = 0.35; Ixx = Izz = Iyy/2 (see header)
  - name: joint_2
    type: revolute
    d: 0.0
    a: 0.4318                                 # C&AH
    alpha: 0.0
    theta: 0.0
    link:
      name: link_2
      mass: 17.4                              # C&AH
      com: [-0.3638, 0.006, 0.2275]           # C&AH
      inertia: [0.13, 0.524, 0.539]           # C&AH
  - name: joint_3
    type: revolute
    d: 0.15005                                # C&AH
    a: 0.0203                                 # C&AH
    alpha: -1.5707963267948966                # C&AH: -pi/2
    theta: 0.0
    link:
      name: link_3
      mass: 4.8                               # C&AH
      com: [-0.0203, -0.0141, 0.070]          # C&AH
      inertia: [0.066, 0.0785, 0.0125]        # C&AH Iyy 0.086 -> 0.0785 (see header)
  - name: joint_4
    type: revolute
    d: 0.4318                                 # C&AH
    a: 0.0
    alpha: 1.5707963267948966                 # C&AH: pi/2
    theta: 0.0
    link:
      name: link_4
      mass: 0.82                              # C&AH
      com: [0.0, 0.019, 0.0]                  # C&AH
      inertia: [1.8e-3, 1.3e-3, 1.8e-3]       # C&AH
  - name: joint_5
    type: revolute
    d: 0.0
    a: 0.0
    alpha: -1.5707963267948966                # C&AH: -pi/2
    theta: 0.0
    link:
      name: link_5
      mass: 0.34                              # C&AH
      com: [0.0, 0.0, 0.0]                    # C&AH
      inertia: [0.3e-3, 0.4e-3, 0.3e-3]       # C&AH
  - name: joint_6
    type: revolute
    d: 0.0
    a: 0.0
    alpha: 0.0
    theta: 0.0
    link:
      name: link_6
      mass: 0.09                              # C&AH
      com: [0.0, 0.0, 0.032]                  # C&AH
      inertia: [0.15e-3, 0.15e-3, 0.04e-3]    # C&AH
