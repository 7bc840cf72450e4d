# Readings of the literature parameters for the report's Tables 2-4, compared side by side by
# `ledyn_paper_tables --variants` (one reading in full: `--variant NAME`). Data, not code: each
# variant names its arms, its source, the variants it builds on (`extends`, applied in order) and
# either an overlay on the arm's model file (fields of named joints, and of their links, replaced)
# or another model file in config/ (`model`). The node's models stay the files themselves ("default").
variants:
  - name: default
    arms: [stanford, puma560]
    source: >-
      config/stanford.yaml (Paul 1981 via Corke's Robotics Toolbox, with the corrections in the
      file: four factor-10 COM slips, a3 = 0, no tool in d6) and config/puma560.yaml (Armstrong,
      Khatib & Burdick 1986, the report's own source), as the node uses them.
  - name: stanford_d6_tool
    arms: [stanford]
    source: >-
      The older Robotics Toolbox transcription of Paul (1981): the 0.263 m tool length in d6
      (shared/reference/arm_parameters.md), which puts link 6's COM 0.418 m from the wrist
      instead of 0.155 m.
    overlay:
      joint_6: {d: 0.263}
  - name: stanford_com_div10
    arms: [stanford]
    source: >-
      Link 1's and link 4's COMs divided by 10: the factor-10 slip corrected in four other
      Stanford COMs, read into these two as well (a reading, no source gives these values).
    overlay:
      joint_1: {link: {com: [0.0, 0.00175, -0.01105]}}
      joint_4: {link: {com: [0.0, 0.0092, -0.0054]}}
  - name: stanford_d6_tool_com_div10
    arms: [stanford]
    source: Both readings above together.
    extends: [stanford_d6_tool, stanford_com_div10]
  - name: stanford_report_J6
    arms: [stanford]
    source: >-
      The report's printed link-6 pseudo-inertia (section 4.2), J6 = (0.51 + m_load) *
      [[0.00059,0,0,0],[0,0.00059,0,0],[0,0,0.0516,0.1554],[0,0,0.1554,1]], as the inertia about
      the COM that it implies: Ixx = Iyy = 0.51 (0.00059 + 0.0516 - 0.1554^2), Izz = 0.51 * 2 * 0.00059.
    overlay:
      joint_6: {link: {inertia: [0.0143008284, 0.0143008284, 0.0006018]}}
  - name: stanford_d6_tool_report_J6
    arms: [stanford]
    source: The tool length in d6 and the report's link-6 inertia together.
    extends: [stanford_d6_tool, stanford_report_J6]
  - name: puma560_report_J6
    arms: [puma560]
    source: >-
      The report's printed link-6 pseudo-inertia (section 4.2), J6 = (0.09 + m_load) *
      [[0.000444,0,0,0],[0,0.000444,0,0],[0,0,0.0029,0.032],[0,0,0.032,1]], as the inertia about
      the COM that it implies: Ixx = Iyy = 0.09 (0.000444 + 0.0029 - 0.032^2), Izz = 0.09 * 2 * 0.000444.
    overlay:
      joint_6: {link: {inertia: [0.0002088, 0.0002088, 0.00007992]}}
  - name: puma560_1994
    arms: [puma560]
    source: >-
      Corke & Armstrong-Helouvry (1994), the "consensus" parameter set of the Robotics Toolbox,
      standard DH (config/puma560_1994.yaml, with the two corrections it explains).
    model: puma560_1994
