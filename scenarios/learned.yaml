# The default scene (the soup can, the camera on the table's far side) with the learned models instead
# of the heuristic sampler: the shipped DexGAN generator (`!DexGan {}` = pretrained://generator) samples
# the candidates and the shipped DexEvaluator ranks them; FFHNet swaps in with `!FFHNet {}`.
# `dexdrake run scenarios/learned.yaml --scenario_name DexGan`.
DexGan:
  random_seed: 0
  simulation_duration: 10.0
  objects:
  - name: tomato_soup_can
    target: true
    pose:
      base_frame: table::table_top
      translation: [-0.05, 0.0, 0.0]
    resting_pose: 0
  cameras:
    camera0:
      name: camera0
      width: 640
      height: 480
      focal: !FovDegrees {y: 45.0}
      depth: true
      label: true
      z_near: 0.1
      z_far: 3.0
      X_PB:
        translation: [0.95, 0.0, 0.75]
        rotation: !Rpy {deg: [-147.0, 0.0, 90.0]}
  grasping:
    generator: !DexGan {}
    num_samples: 400
    evaluator:
      checkpoint: pretrained://evaluator
      threshold: 0.0
  visualization:
    publish_contacts: false
