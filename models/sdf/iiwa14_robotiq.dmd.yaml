# The Kuka iiwa 14 with the Robotiq 3-finger hand on its flange (Drake model directives).
# Load with pydrake.multibody.parsing LoadModelDirectives + ProcessModelDirectives (see
# dexdrake.arm.add_arm_and_hand), or include it from another directives file:
#   - add_directives: {file: package://dexdrake/iiwa14_robotiq.dmd.yaml}
# Frames: W world; iiwa14::iiwa_link_0 (the base) is welded at the world origin, +z up.
directives:
- add_model:
    name: iiwa14
    file: package://dexdrake/iiwa14.sdf
    # dexdrake.arm.HOME (rad).
    default_joint_positions:
      iiwa_joint_1: [-0.29]
      iiwa_joint_2: [0.45]
      iiwa_joint_3: [0.44]
      iiwa_joint_4: [-1.64]
      iiwa_joint_5: [-0.19]
      iiwa_joint_6: [1.09]
      iiwa_joint_7: [-0.86]
- add_weld:
    parent: world
    child: iiwa14::iiwa_link_0
- add_model:
    name: robotiq_3f
    file: package://dexdrake/robotiq_3f.sdf
    # dexdrake.hand.OPEN (rad; each finger at its open limits, the scissor at 0).
    default_joint_positions:
      finger_1_joint_1: [0.0495]
      finger_1_joint_2: [0.0]
      finger_1_joint_3: [-0.0523]
      finger_2_joint_1: [0.0495]
      finger_2_joint_2: [0.0]
      finger_2_joint_3: [-0.0523]
      finger_middle_joint_1: [0.0495]
      finger_middle_joint_2: [0.0]
      finger_middle_joint_3: [-0.0523]
      palm_finger_1_joint: [0.0]
      palm_finger_2_joint: [0.0]
# X_FP, flange F -> palm P: +90 deg about the flange x axis maps the palm's +y (the fingers'
# direction, = the grasp frame's +x, the approach) onto the flange's +z; the palm origin sits
# 0.0624 m out along the flange axis, so the palm's back face (palm y = -0.0624) lies on the flange
# plane, centred on it (the same as welding robotiq_3f::robotiq_mount to the flange with identity).
# The grasp frame palm_link_robotiq G is then at p_FG = (0.02, 0, 0.0624) with
# R_FG = [[0, 0, -1], [0, 1, 0], [1, 0, 0]]: G +x = F +z, G +y = F +y, G +z = F -x.
# Keep equal to dexdrake.arm.FLANGE_PALM_RPY and FLANGE_TO_PALM_ORIGIN.
- add_weld:
    parent: iiwa14::iiwa_flange
    child: robotiq_3f::palm
    X_PC:
      translation: [0.0, 0.0, 0.0624]
      rotation: !Rpy {deg: [90.0, 0.0, 0.0]}
