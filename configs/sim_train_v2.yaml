# The recipes for the retrain on datasets/sim_train_v2 (the datasheet lift trial's data), not yet a
# shipped model: configs/pretrained.yaml holds the recipes of the shipped one. When the model trained
# from this file is shipped, it replaces configs/pretrained.yaml.
#
#   dexdrake train gan --data datasets/sim_train_v2 --out runs/gan_v2 --config configs/sim_train_v2.yaml --config_name generator
#   dexdrake bench gate --config configs/sim_train_v2.yaml --steps 6000     # the fitting gate of this recipe
#
# Keys are the fields of dexdrake.learning.recipes.TrainingRecipe; docs/training.md ("The fitting gate")
# has the measurements behind every value.

# generator/ and discriminator/: the set generator (128 slots), the recipe of the fitting gate (at
# batch 8 with 4 slots per view for the discriminator it gave 94 % precision / 93 % coverage in 6,000
# steps on spray_bottle_00@pose0; docs/training.md has the run at these values). Every positive of a
# view's resting pose is assigned a slot at every visit (positives_per_item = slots; larger groups give
# a random 128 each epoch). Batch 32, as the pilot on 881 shards that generalised (docs/training.md): one
# CPU thread trains a view in 15 ms at batch 32, 33-40 ms at batch 8 (measured beside datagen). The
# discriminator still trains (the `+discriminator` scorer), on two slots per view: its term is off in the
# generator's loss, as on the gate, so it does not change the generator's updates.
generator:
  model: gan
  slots: 128
  positives_per_item: 128
  latent_samples: 2
  normalization: layer
  adversarial_weight: 0.0
  learning_rate: 1.0e-3
  learning_rate_schedule: cosine
  weight_decay: 0.0
  batch_size: 32
  epochs: 30
  keep: last
  store_half: true
  threads: 1
