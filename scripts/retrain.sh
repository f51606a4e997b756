#!/usr/bin/env bash
# The whole retrain on the half-space trial's data, resumable across working sessions (issues 9, 10):
#
#   scripts/retrain.sh MINUTES [STEP ...]
#
# runs the first unfinished steps (all of them, in order, or only the STEPs named) for at most MINUTES
# and stops in time; run it again to go on. Every step resumes where it stopped: datagen runs keep their
# finished shards (--stop-after), training stops between epochs with its state saved (--stop-after,
# then --resume), the benchmark keeps its finished trials (--stop-after, the same command goes on).
#
# Steps (configs/pretrained.yaml has the recipes):
#   data            datasets/sim_train_v3: the training split (~54,000 trials; hours with 2 workers)
#   views           its view cache (BPS of the compact shards; ~12 minutes when missing)
#   generator       runs/model_v3/runs/generator: the set generator (and discriminator), and beside it
#                   runs/model_v3/runs/ffhnet: FFHNet (one thread each: both cores busy)
#   proposals       datasets/proposals_train_v3, proposals_parts_train_v3: that generator's and the
#                   heuristic's proposals, scene-checked and executed (the evaluator's own mix)
#   test_proposals  datasets/proposals_test_v3, proposals_parts_test_v3: the same on test objects, for
#                   `dexdrake metrics evaluator` (ROC AUC, pick against the oracle); the model step's
#                   evaluator trains beside it in the background (one thread), once the proposals are done
#   model           runs/model_v3: `dexdrake train all` (the evaluator; the generator and FFHNet are done)
#   benchmark       runs/model_v3/results: `dexdrake evaluate`, 16 test objects x 20 trials x 3 seeds
#                   (~75 minutes with 2 workers; resumable, its finished trials are journaled)
# Shipping (copying runs/model_v3's generator/, discriminator/, evaluator/, ffhnet/ into
# dexdrake/learning/pretrained/ and the results into docs/results/) is left to a person who has read them.
set -euo pipefail
cd "$(dirname "$0")/.."

if [[ $# -lt 1 || ! "$1" =~ ^[0-9]+$ ]]; then
    echo "usage: scripts/retrain.sh MINUTES [data|views|generator|proposals|test_proposals|model|benchmark ...]" >&2
    exit 2
fi
deadline=$(( $(date +%s) + 60 * $1 ))
shift
steps=("$@")
[[ ${#steps[@]} -gt 0 ]] || steps=(data views generator proposals test_proposals model benchmark)

# The commands, the folders and the worker count can be changed from the environment (the tests do).
DEXDRAKE=${DEXDRAKE:-.venv/bin/dexdrake}
PYTHON=${PYTHON:-.venv/bin/python}
DATASETS=${RETRAIN_DATASETS:-datasets}
MODEL=${RETRAIN_MODEL:-runs/model_v3}
WORKERS=${RETRAIN_WORKERS:-2}
# The guarded approach may go on this far past each grasp until the hand meets the object (m): the
# benchmark's execution (dexdrake evaluate's default), so the proposals are labelled with it too.
OVERSHOOT=0.02
TRAIN=$DATASETS/sim_train_v3
TEST=$DATASETS/sim_test_v3
GENERATOR=$MODEL/runs/generator
FFHNET=$MODEL/runs/ffhnet
CONFIG=configs/pretrained.yaml
TEST_OBJECTS="cracker_box mustard_bottle pudding_box mug pitcher_base bleach_cleanser tomato_soup_can
    mini_soccer_ball power_drill hammer spatula sugar_box gelatin_box potted_meat_can tuna_fish_can tennis_ball"

minutes_left() { echo $(( (deadline - $(date +%s)) / 60 )); }
log() { echo "retrain: $*" >&2; }

# 0 when DIR's summary.json says the run is complete.
complete() {
    "$PYTHON" -c 'import json, sys; sys.exit(0 if json.load(open(sys.argv[1])).get("complete") else 1)' \
        "$1/summary.json" 2>/dev/null
}

# Minutes one datagen process runs at most before the next one goes on (a fresh Dask cluster): Drake's
# Python bindings keep part of every diagram built, ~90 MB a proposal shard in each worker (9 GB each
# after two hours, with 24 GB on the machine), and a new process gives it back.
CHUNK=${RETRAIN_DATAGEN_CHUNK:-60}

# A datagen run (its arguments after --out DIR) until it completes or the time is up, in slices of at
# most CHUNK minutes while each slice adds shards; 1 when not complete.
datagen() {
    local out=$1
    shift
    complete "$out" && return 0
    local left before
    while true; do
        left=$(minutes_left)
        (( left >= 2 )) || { log "no time left for $out"; return 1; }
        (( left <= CHUNK )) || left=$CHUNK
        before=$(find "$out" -maxdepth 1 -name '*.h5' 2>/dev/null | wc -l)
        "$DEXDRAKE" datagen --out "$out" "$@" --workers "$WORKERS" --stop-after "$left" || true
        complete "$out" && return 0
        # A slice that added no shard failed rather than ran out of time: stop here.
        (( $(find "$out" -maxdepth 1 -name '*.h5' 2>/dev/null | wc -l) > before )) || return 1
    done
}

# A training run: `dexdrake train ARGS... --out DIR` under the time limit. A single model resumes from
# DIR's last checkpoint (training_state.pt) and starts over (--force) in a DIR left without one; `all`
# resumes every run of DIR that has a checkpoint (a finished one returns at once).
train() {
    local out=$1
    shift
    local left
    left=$(minutes_left)
    (( left >= 2 )) || { log "no time left for $out"; return 1; }
    local again=()
    if [[ $1 == all ]]; then
        if [[ -d "$out" ]]; then again=(--resume); fi
    elif [[ -e "$out/training_state.pt" ]]; then
        again=(--resume)
    elif [[ -d "$out" && -n "$(ls -A "$out")" ]]; then
        again=(--force)
    fi
    # --stop-after ends the run between epochs with its state saved; timeout is the backstop.
    timeout --signal=INT "$(( left + 10 ))m" "$DEXDRAKE" train "$@" --out "$out" "${again[@]}" \
        --stop-after "$left" --no-progress
}

# The FFHNet run the generator step starts in the background: the model step and the script's exit wait
# for it (it stops by the deadline on its own); its status does not decide the generator step's.
ffhnet_job=""
wait_for_ffhnet() {
    [[ -n $ffhnet_job ]] || return 0
    wait "$ffhnet_job" || log "the FFHNet run ($FFHNET) stopped unfinished; the model step resumes it"
    ffhnet_job=""
}

# The evaluator's run (`train all` on MODEL), which the test_proposals step starts in the background: it
# needs only the training proposals, so it trains (one thread) while the test objects' proposals are
# labelled; the model step waits for it and runs `train all` again (finished: it returns at once).
evaluator_job=""
recipes() {
    # The committed recipes read the v3 proposals under datasets/; this run's copy reads them under
    # $DATASETS (the same folder unless RETRAIN_DATASETS moves it, as the tests do).
    mkdir -p "$MODEL"
    sed "s#^\(  proposals: \)datasets/proposals_train_v3,datasets/proposals_parts_train_v3\$#\1$DATASETS/proposals_train_v3,$DATASETS/proposals_parts_train_v3#" \
        "$CONFIG" > "$MODEL/recipes.yaml"
    grep -q "proposals_train_v3,$DATASETS/proposals_parts_train_v3" "$MODEL/recipes.yaml" \
        || { log "$CONFIG's evaluator proposals are not the ones this script replaces; edit it"; exit 2; }
}
wait_for_evaluator() {
    [[ -n $evaluator_job ]] || return 0
    wait "$evaluator_job" || log "the evaluator's run ($MODEL) stopped unfinished; the model step resumes it"
    evaluator_job=""
}
trap 'wait_for_ffhnet; wait_for_evaluator' EXIT

# The proposal steps label the generator step's run: without it (a fresh machine), a one-line error
# instead of starting the evaluator's `train all` beside a datagen that cannot run.
need_generator() {
    [[ -e $GENERATOR/training_state.pt ]] && return 0
    log "$GENERATOR has no generator run: run the generator step first, or label the shipped generator's"
    log "proposals with \`dexdrake datagen --proposals pretrained ...\` (docs/training.md)"
    return 1
}

# Each step's commands are joined by && : inside the `case ... esac || ...` below, `set -e` does not stop
# at a failed command, so a step's status must be that of its first failure.
for step in "${steps[@]}"; do
    log "step $step ($(minutes_left) minutes left)"
    case $step in
        data)
            datagen "$TRAIN" --split train --grasps-per-object 900 --views-per-object 300 --poses-per-object 6 \
                --grasps-per-shard 50 --seed 0 --compact ;;
        views)
            "$DEXDRAKE" datagen --out "$TRAIN" --render-views --workers "$WORKERS" ;;
        generator)
            # FFHNet needs only the training split: it trains beside the generator (one thread each), so
            # neither core idles, and goes on into the next steps if it takes longer; the model step waits
            # for it, and its `train all` finds the run finished (or resumes it).
            train "$FFHNET" vae --data "$TRAIN" --config "$CONFIG" --config_name ffhnet &
            ffhnet_job=$!
            train "$GENERATOR" gan --data "$TRAIN" --config "$CONFIG" --config_name generator ;;
        proposals)
            need_generator &&
            datagen "$DATASETS/proposals_train_v3" --proposals "$GENERATOR" --split train \
                --approach-overshoot "$OVERSHOOT" &&
            datagen "$DATASETS/proposals_parts_train_v3" --proposals "$GENERATOR" --split train \
                --approach-overshoot "$OVERSHOOT" --generated-per-scene 0 --heuristic-per-scene 0 --part-aimed-per-scene 8 --scenes-per-object 10 ;;
        test_proposals)
            wait_for_ffhnet
            if need_generator; then
                if complete "$DATASETS/proposals_train_v3" && complete "$DATASETS/proposals_parts_train_v3"; then
                    recipes
                    train "$MODEL" all --data "$TRAIN" --config "$MODEL/recipes.yaml" &
                    evaluator_job=$!
                fi
                datagen "$DATASETS/proposals_test_v3" --proposals "$GENERATOR" --split test --scenes-per-object 10 \
                    --approach-overshoot "$OVERSHOOT" &&
                datagen "$DATASETS/proposals_parts_test_v3" --proposals "$GENERATOR" --split test \
                    --approach-overshoot "$OVERSHOOT" --generated-per-scene 0 --heuristic-per-scene 0 --part-aimed-per-scene 8 --scenes-per-object 10
            else
                false
            fi ;;
        model)
            wait_for_ffhnet
            wait_for_evaluator
            recipes
            train "$MODEL" all --data "$TRAIN" --config "$MODEL/recipes.yaml" ;;
        benchmark)
            # Resumable: `dexdrake evaluate --report DIR` journals every finished trial and goes on from
            # there; the journal is gone and sim_benchmark.json written once all 960 scenes are done.
            report=$MODEL/results
            if [[ -f $report/sim_benchmark.json && ! -e $report/evaluate_journal.jsonl ]]; then
                log "the benchmark is complete ($report)"
            else
                left=$(minutes_left)
                # The metrics (MAGD, coverage) come after the last trial: leave them a few minutes.
                (( left >= 10 )) || { log "no time left for the benchmark"; false; } &&
                # The set generator's samples past its existing slots are its other slots, by existence
                # probability, instead of repeats (GeneratorConfig.fill_slots; docs/training.md). `train all`
                # writes generator/ without it (the run predates the field): set it before every slice, in
                # the same bytes each time, so the journal's model fingerprint stays.
                { [[ ! -f $MODEL/generator/config.yaml ]] || "$PYTHON" -c \
                    'import sys; from dexdrake.learning.checkpoints import set_fill_slots; set_fill_slots(sys.argv[1])' \
                    "$MODEL/generator"; } &&
                # shellcheck disable=SC2086  # the object names are words
                timeout --signal=INT "$(( left + 5 ))m" "$DEXDRAKE" evaluate --objects $TEST_OBJECTS --trials 20 \
                    --seeds 0 1 2 --workers "$WORKERS" --model "$MODEL" --report "$report" --metrics --data "$TEST" \
                    --approach-overshoot "$OVERSHOOT" \
                    --stop-after "$(( left - 5 ))" --no-progress
            fi ;;
        *)
            log "unknown step '$step' (data, views, generator, proposals, test_proposals, model, benchmark)"
            exit 2 ;;
    esac || { log "step $step is not finished; run the script again to go on"; exit 1; }
done
log "done: ${steps[*]}"
