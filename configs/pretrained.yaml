# The recipes of the shipped model (dexdrake/learning/pretrained/, its README is the model card): one
# named recipe per network folder, each the settings of one `dexdrake train` run on datasets/sim_train_v3
# (the half-space table trial's data, docs/dataset.md).
#
#   dexdrake datagen --out datasets/sim_train_v3 --render-views          # the view cache, ~5 min, once
#   dexdrake train all --data datasets/sim_train_v3 --out runs/model --config configs/pretrained.yaml
#
# writes the whole model folder (generator/, discriminator/, evaluator/, ffhnet/; the runs under
# runs/model/runs/NAME; about 60 + 52 + 45 minutes on one thread each, side by side on two cores: 65 min).
# The evaluator learns from executed proposals of a generator of this file's `generator` recipe, labelled
# before it trains (the shipped evaluator's: datasets/proposals_train_v3 and datasets/proposals_parts_train_v3,
# with the guarded approach that goes on up to 2 cm past the grasp until contact):
#
#   dexdrake train gan --data datasets/sim_train_v3 --out runs/model/runs/generator \
#       --config configs/pretrained.yaml --config_name generator [--resume]
#   dexdrake datagen --proposals runs/model/runs/generator --split train --out datasets/proposals_train_v3 \
#       --workers 2 --approach-overshoot 0.02         # 40 scenes x (8 generated + 4 heuristic) per object
#   dexdrake datagen --proposals runs/model/runs/generator --split train --out datasets/proposals_parts_train_v3 \
#       --workers 2 --approach-overshoot 0.02 --generated-per-scene 0 --heuristic-per-scene 0 \
#       --part-aimed-per-scene 8 --scenes-per-object 10
#   dexdrake train all --data datasets/sim_train_v3 --out runs/model --config configs/pretrained.yaml --resume
#
# (scripts/retrain.sh MINUTES runs these steps across working sessions.) The set generator's samples past
# its existing slots are its other slots by probability (fill_slots), set in the shipped generator/
# config.yaml after training: `python -c 'from dexdrake.learning.checkpoints import set_fill_slots;
# set_fill_slots("runs/model/generator")'`.
#
#   dexdrake bench gate --steps 6000                  # the fitting gate of the generator recipe (passes)
#
# Keys are the fields of dexdrake.learning.recipes.TrainingRecipe; --config_text and the command-line
# flags override them. docs/training.md ("The fitting gate", "The retrain on the complete data") has the
# measurements behind every value.

# generator/ and discriminator/: the set generator (128 slots), the recipe that passes the fitting gate:
# 97.5 % precision / 99.9 % coverage in 6,000 steps on spray_bottle_00@pose0 (at batch 8 with 4
# discriminator slots per view: 94 % / 93 %; docs/training.md). Every positive of a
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
  # A resumable state every 2 epochs (~10 minutes on this machine): a run spans sessions.
  checkpoint_every: 2
  keep: last
  store_half: true
  threads: 1

# evaluator/: the DexEvaluator at the shipped recipe's schedule, with 30 % of every epoch's items drawn
# from the generator's own executed proposals (and the heuristic's, on the same scenes), so that it ranks
# what it will be shown (issue 10, part 3; docs/training.md).
evaluator:
  model: evaluator
  proposals: datasets/proposals_train_v3,datasets/proposals_parts_train_v3
  proposal_share: 0.3
  store_half: true
  epochs: 30
  batch_size: 256
  threads: 1

# ffhnet/: the FFHNet cVAE (its decoder is shipped), the least collapsed of the recipes measured on the
# gate (docs/training.md, "FFHNet on the gate"): LayerNorm, the cosine fall, the KL weight 1e-4 warmed up
# over the first half of the run. Every cVAE recipe tried stays collapsed on the gate's group (samples
# 0.3-2.4 mm apart where its lifted grasps are 77 mm apart); this one is the fairest comparison we have.
ffhnet:
  model: vae
  normalization: layer
  learning_rate: 5.0e-4
  learning_rate_schedule: cosine
  kl_weight: 1.0e-4
  kl_warmup_epochs: 15
  batch_size: 32
  samples_per_view: 2
  epochs: 30
  store_half: true
  threads: 1

# The vanilla cGAN of the ablation (not shipped; `train all` skips it): the paper's architecture with no
# distance losses, the first data set's settings (not rerun on datasets/sim_train_v2 or v3).
cgan:
  model: gan
  distance_losses: false
  learning_rate: 5.0e-4
  samples_per_view: 2
  epochs: 20
  threads: 1
