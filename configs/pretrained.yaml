# The recipes of the shipped model (dexdrake/learning/pretrained/, its README is the model card): one
# named recipe per network folder, each the settings of one `dexdrake train` run on datasets/sim_train.
#
#   dexdrake train all --data datasets/sim_train --out runs/model --config configs/pretrained.yaml
#
# writes the whole model folder (generator/, discriminator/, evaluator/, ffhnet/; the runs under
# runs/model/runs/NAME). One network at a time:
#
#   dexdrake train gan --data datasets/sim_train --out runs/gan --config configs/pretrained.yaml --config_name generator
#   dexdrake train evaluator --data datasets/sim_train --out runs/evaluator --config configs/pretrained.yaml
#   dexdrake train vae --data datasets/sim_train --out runs/ffhnet --config configs/pretrained.yaml
#
# Keys are the fields of dexdrake.learning.recipes.TrainingRecipe; --config_text and the command-line
# flags override them. Why each value departs from the paper's: the model card and docs/training.md.

# generator/ and discriminator/: DexGAN. Shipped at the epoch-15 snapshot: the lowest training distance
# loss of the snapshots saved every 5 epochs (the run was stopped after epoch 19; the loss rose after 15).
generator:
  model: gan
  keep: lowest:loss_distance
  store_half: true
  distance_target: chamfer
  latent_samples: 16
  positives_per_item: 16
  learning_rate: 5.0e-4
  samples_per_view: 2
  epochs: 30
  threads: 1

# evaluator/: the DexEvaluator, batch 256 (with the paper's 1024 it learnt only the class prior).
evaluator:
  model: evaluator
  store_half: true
  epochs: 30
  batch_size: 256
  threads: 1

# ffhnet/: the FFHNet cVAE (its decoder is shipped, checkpoints.save_decoder).
ffhnet:
  model: vae
  store_half: true
  batch_size: 32
  learning_rate: 5.0e-4
  samples_per_view: 2
  epochs: 30
  threads: 1

# The vanilla cGAN of the ablation (not shipped; `train all` skips it).
cgan:
  model: gan
  distance_losses: false
  learning_rate: 5.0e-4
  samples_per_view: 2
  epochs: 20
  threads: 1
