# Stanford arm, as the report takes it (Zomaya & Morris 1988, ref. [1]): Paul (1981), Robot
# Manipulators, Tables 6.5/6.6, standard DH, as transcribed in Corke's Robotics Toolbox and quoted in
# shared/reference/arm_parameters.md ("RTB" below). Units: m, kg, kg·m²; inertias about the link COM
# in the link frame, products of inertia zero. Joint 3 is prismatic (m, m/s, m/s²).
#
# Problems found in the transcription, and how this file resolves them:
# - COMs of 1.054, 6.447 and 1.554 m cannot belong to an arm whose boom is about 1 m long, and the
#   report itself puts link 6's COM at 0.1554 m (its J6 in section 4.2): a factor-10 slip. Here
#   r2_y = -0.1054, r3_z = -0.6447, r6_z = 0.1554.
# - a3 = 0.0203 is the PUMA's a3, copied by mistake: a3 = 0 here, as in older transcriptions.
#   The tool length (0.263 m in d6 in older transcriptions) is not part of the arm: d6 = 0.
# - Link 5's row is shifted by one column against the older transcription; this file takes the older
#   one, r5 = (0, 0, 0.0566) (same factor-10 correction as above), I5 = (0.003, 0.003, 0.0004).
# - "q3 = 0.4" in the report is read as 0.4 m of extension, inside the 0.305-1.27 m travel.
# - The report's link-6 pseudo-inertia does not follow from the tabulated inertias by Paul's
#   definition; this file keeps the tabulated inertias, from which J6 follows by the report's formula.
name: stanford
description: Stanford arm (Scheinman), Paul 1981 parameters with the corrections above, standard DH
dh_convention: standard
gravity: [0.0, 0.0, -9.81]                   # z0 up
joints:
  - name: joint_1
    type: revolute
    d: 0.412                                  # RTB
    a: 0.0
    alpha: -1.5707963267948966                # RTB: -pi/2
    theta: 0.0
    link:
      name: link_1
      mass: 9.29                              # RTB
      com: [0.0, 0.0175, -0.1105]             # RTB
      inertia: [0.276, 0.255, 0.071]          # RTB
  - name: joint_2
    type: revolute
    d: 0.154                                  # RTB
    a: 0.0
    alpha: 1.5707963267948966                 # RTB: pi/2
    theta: 0.0
    link:
      name: link_2
      mass: 5.01                              # RTB
      com: [0.0, -0.1054, 0.0]                # RTB -1.054, corrected by 1/10 (see header)
      inertia: [0.108, 0.018, 0.100]          # RTB
  - name: joint_3
    type: prismatic
    theta: -1.5707963267948966                # RTB: theta_3 = -pi/2 (fixed)
    d: 0.0                                    # variable: q3 is the extension in m
    a: 0.0                                    # RTB 0.0203 is the PUMA's; older transcriptions 0
    alpha: 0.0
    limits: {lower: 0.305, upper: 1.27}       # boom travel, shared/reference/arm_parameters.md
    link:
      name: link_3
      mass: 4.25                              # RTB
      com: [0.0, 0.0, -0.6447]                # RTB -6.447, corrected by 1/10 (see header)
      inertia: [2.51, 2.51, 0.006]            # RTB
  - name: joint_4
    type: revolute
    d: 0.0
    a: 0.0
    alpha: -1.5707963267948966                # RTB: -pi/2
    theta: 0.0
    link:
      name: link_4
      mass: 1.08                              # RTB
      com: [0.0, 0.092, -0.054]               # RTB
      inertia: [0.002, 0.001, 0.001]          # RTB
  - name: joint_5
    type: revolute
    d: 0.0
    a: 0.0
    alpha: 1.5707963267948966                 # RTB: pi/2
    theta: 0.0
    link:
      name: link_5
      mass: 0.630                             # RTB
      com: [0.0, 0.0, 0.0566]                 # older transcription 0.566, corrected by 1/10
      inertia: [0.003, 0.003, 0.0004]         # older transcription (RTB's row is shifted)
  - name: joint_6
    type: revolute
    d: 0.0                                    # tool (0.263 m) excluded, see header
    a: 0.0
    alpha: 0.0
    theta: 0.0
    link:
      name: link_6
      mass: 0.51                              # RTB
      com: [0.0, 0.0, 0.1554]                 # RTB 1.554 corrected; the report's J6 has 0.1554
      inertia: [0.013, 0.013, 0.0003]         # RTB
