# The default scenario (`dexdrake run` with no argument): the iiwa 14 with the Robotiq 3F hand, the table
# in front of it (top surface at world z = 0), one soup can resting upright 0.5 m in front of the arm,
# and one RGB-D camera (depth + label) looking at the table from its far side. Every field not given
# here takes the dexdrake.scenario.Scenario default; `dexdrake run --scenario_text '{...}'` overrides.
Default:
  random_seed: 0
  simulation_duration: 10.0
  objects:
  - name: tomato_soup_can
    target: true
    # X_TO in the table-top frame T (z up, on the surface); the can rests in its most likely pose.
    pose:
      base_frame: table::table_top
      translation: [-0.05, 0.0, 0.0]
    resting_pose: 0
  grasping:
    generator: !Heuristic {}
    num_samples: 400
