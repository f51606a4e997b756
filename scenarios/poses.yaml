# The same object (the test-split mug) in several poses on the table. `pose` is X_TO in the table-top
# frame T; with `resting_pose: k` the object rests in its k-th stable pose and `pose` only moves it in
# x, y and turns it about z. `resting_pose: null` takes `pose` as the full X_TO (the object then
# settles when the simulation starts).
MugCentre:
  objects:
  - {name: mug, target: true, pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}}
MugLeftTurned:
  objects:
  - name: mug
    target: true
    pose:
      base_frame: table::table_top
      translation: [-0.05, 0.15, 0.0]
      rotation: !Rpy {deg: [0.0, 0.0, 90.0]}
MugRightBack:
  objects:
  - name: mug
    target: true
    pose:
      base_frame: table::table_top
      translation: [-0.15, -0.15, 0.0]
      rotation: !Rpy {deg: [0.0, 0.0, -45.0]}
MugOnItsSide:
  objects:
  - {name: mug, target: true, resting_pose: 1, pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}}
MugFar:
  objects:
  - {name: mug, target: true, pose: {base_frame: table::table_top, translation: [0.1, 0.05, 0.0]}}
MugDropped:
  # Given as a full pose 3 cm above the table, tilted: it falls and settles.
  objects:
  - name: mug
    target: true
    resting_pose: null
    pose:
      base_frame: table::table_top
      translation: [-0.05, 0.0, 0.09]
      rotation: !Rpy {deg: [20.0, 0.0, 30.0]}
