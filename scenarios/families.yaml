# One scenario per object family of the library (its first training variant, `<family>_00`), resting
# in its most likely pose 0.5 m in front of the arm. Scenario names are CamelCase family names.

Hammer:
  objects:
  - name: hammer_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Mug:
  objects:
  - name: mug_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Pan:
  objects:
  - name: pan_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

SprayBottle:
  objects:
  - name: spray_bottle_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Brush:
  objects:
  - name: brush_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Drill:
  objects:
  - name: drill_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Bottle:
  objects:
  - name: bottle_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Knife:
  objects:
  - name: knife_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Spatula:
  objects:
  - name: spatula_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Box:
  objects:
  - name: box_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Cylinder:
  objects:
  - name: cylinder_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Sphere:
  objects:
  - name: sphere_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Capsule:
  objects:
  - name: capsule_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Ellipsoid:
  objects:
  - name: ellipsoid_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

LShape:
  objects:
  - name: l_shape_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

TShape:
  objects:
  - name: t_shape_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Dumbbell:
  objects:
  - name: dumbbell_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}

Cross:
  objects:
  - name: cross_00
    target: true
    pose: {base_frame: table::table_top, translation: [-0.05, 0.0, 0.0]}
