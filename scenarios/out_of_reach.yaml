# The target stands on the table's far corner, about 1.1 m from the iiwa's base axis: beyond the arm's
# 0.82 m reach. The run must end with a clear "no reachable grasp" result, not a crash.
OutOfReach:
  objects:
  - name: tomato_soup_can
    target: true
    pose: {base_frame: table::table_top, translation: [0.35, 0.5, 0.0]}
