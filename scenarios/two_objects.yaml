# Two objects on the table; the grasp pipeline picks the one marked `target: true`.
TwoObjects:
  objects:
  - name: tomato_soup_can
    model_name: distractor_can
    pose: {base_frame: table::table_top, translation: [-0.05, 0.15, 0.0]}
  - name: mustard_bottle
    model_name: target_bottle
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, -0.1, 0.0]}
TwoObjectsTargetFirst:
  objects:
  - name: foam_brick
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}
  - name: tennis_ball
    pose: {base_frame: table::table_top, translation: [0.1, 0.1, 0.0]}
