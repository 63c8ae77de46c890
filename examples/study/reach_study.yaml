# A within-subject study of three controllers on the paper's reach task (four blocks on a table).
# Run a participant:  maples-drake study examples/study/reach_study.yaml --participant P01
# Every field, with its unit: maples_drake/assembly/study.py (and docs/study.md).
name: reach_four_blocks
conditions:
  - {controller: teleop, label: direct}
  - {controller: blend, label: blending, overrides: {blend: {max_confidence: 0.8}}}
  - {controller: policy, label: maples}
tasks:
  - name: reach
    scenario: ../../diagrams/pick_four_blocks.yaml
    targets: [0, 1, 2, 3]          # goal (block) index of each trial, in turn
trials_per_condition: 8
practice:
  trials: 2
  controller: teleop
counterbalancing:
  method: latin_square             # or balanced_shuffle (with seed)
  participants: 12                 # a multiple of 6: three conditions need 2 x 3 orders
  shuffle_targets: true
  seed: 1
questionnaires:
  tlx: true                        # raw NASA-TLX, six 0-100 scales
  likert:
    points: 7
    anchors: [strongly disagree, strongly agree]
    items:
      - I felt in control of the robot.
      - The robot did what I wanted.
      - I would like to use this robot again.
instructions:                      # optional: every text shown has a default
  condition: "Condition {condition}: move the robot to the highlighted block."
trial:
  time_limit_s: 30.0               # simulated seconds
  give_up_key: KeyG
  realtime_rate: 1.0
  break_s: 30.0                    # shortest break between conditions
  hold_s: 0.3                      # success once the tool stays within success_radius this long
