#!/usr/bin/env bash
# The GPU runs behind docs/performance.md and docs/results.md, on any CUDA machine where the package
# is installed (`pip install .` or `pip install -e .`; a machine without network can install the
# wheels of warp-lang, newton, mujoco-warp, mujoco, trimesh and gymnasium-robotics from a folder).
# DGN: a DexGraspNet folder (dataset/, meshdata/) for the real-data rows (default .dgn).
#
#   setsid nohup bash benchmarks/gpu.sh fidelity >/dev/null 2>&1 </dev/null &   # Table II after the fidelity work
#   setsid nohup bash benchmarks/gpu.sh all >/dev/null 2>&1 </dev/null &        # the earlier benchmark chain
#   setsid nohup bash benchmarks/gpu.sh throughput_only >/dev/null 2>&1 </dev/null &   # SymOpt on the sample, then throughput()
#   ... gpu.sh symopt_only              # SymOpt alone: the sample, the demo set, bench_symopt --job
#   ... gpu.sh scale                    # symopt_only's stages and seed_scale (many objects seeded in one batch)
#   ... gpu.sh ab                       # BASE_SITE=DIR: an earlier version's SymOpt against this one's (AB_ROUNDS)
#   ... gpu.sh stream_vs                # the sample's SymOpt as one stream and object by object, pair by pair
#   ... gpu.sh invariance               # bench_invariance (BASE_SITE: both versions), stream_vs, then ab
#   ... gpu.sh step_sizes               # SymOpt's step at 64 to 4,096 pairs and two profiles (latency against work)
#   ... gpu.sh checks                   # bench_invariance, the sample's SymOpt, sweep_packs, full_grids, step_sizes
#   ... gpu.sh levers                   # the sample's SymOpt, trace_validate, then validate_levers (solver options, steps)
#   ... gpu.sh overlap                  # OVERLAP_DATA=DIR: its sweep with batches built after and during the last one's
#                                       # run, all its pairs (overlapped; --pack objects against groups),
#                                       # scenes reused or not (1,024 worlds),
#                                       # trace_validate, then max_steps_bench
#   ... gpu.sh packs                    # PACKS_DATA=DIR: all its pairs by --pack objects, groups and object (twice),
#                                       # the suite's CUDA tests, then scenes reused or not (1,024 worlds)
#   ... gpu.sh reuse                    # PACKS_DATA=DIR: scenes reused on CUDA against every batch built (1,024 worlds)
#   ... gpu.sh contacts                 # PACKS_DATA=DIR: one contact a convex pair (multiccd off) and a smaller
#                                       # solver room against the defaults
#   ... gpu.sh graph                    # SymOpt's step as one CUDA graph against the eager step (DGN's pairs)
#   ... gpu.sh real_size                # PACKS_DATA=DIR: its sweep with each object's pairs REPEAT times over (groups of
#                                       # a full DexGraspNet object's size), --pack object against groups
#   ... gpu.sh real_job                 # PACKS_DATA=DIR: graph and the sample's SymOpt with every source (Newton
#                                       # compiling beside), then real_size
#   ... gpu.sh stall                    # graph, then the stall test and the refinement's step count swept on the
#                                       # sample with every source (bench_max_steps --field)
#   ... gpu.sh stream_fix               # BASE_SITE=DIR: the CUDA stream tests, the graph, the step by both versions
#   ... gpu.sh balance_e2e              # BASE_SITE=DIR: the sample with every source, then the demo set, by DIR's
#                                       # version, this one, with --hand-grid 0.5, this one again; bench_balance; the
#                                       # step by the hand links' grid step; the demo set's SymOpt under cProfile
#   ... gpu.sh hand_e2e                 # the step by the hand links' grid step; then the CLI with --hand-grid 0.5
#                                       # against the default before and after, on the sample and the demo set
#   ... gpu.sh grid_e2e                 # the step by the objects' grid size; the step by BASE_OLD=DIR and this version;
#                                       # then ab (BASE_SITE=DIR) on the sample with every source and the demo set
#   ... gpu.sh stall_e2e                # graph (and its pieces), a full batch's step profiled, the sample's SymOpt
#                                       # by the CLI with and without --stall-steps 60, then the refinement's step
#                                       # count (the baseline before and after)
#   ... gpu.sh full_contacts            # PACKS_DATA=DIR: Dir2Grasp with and without an unsegmented pool (d2g_full),
#                                       # Newton compiling beside, then contacts
#   ... gpu.sh d2g_reuse                # d2g_only's Dir2Grasp stages (no bench_step), Newton compiling beside, then reuse
#   ... gpu.sh full_grids               # the full check's object grid at three steps and its stop at the threshold
#                                       # (GRID_DATA: a dataset's kept pairs as well)
#   ... gpu.sh profile                  # cProfile of the sample's and the 27 demo objects' SymOpt (SYMOPT_ARGS: more options)
#   ... gpu.sh quick                    # bench_step and the sample's SymOpt alone (a short device budget)
#   ... gpu.sh short                    # no Newton: bench_step, the sample's SymOpt, batched seeding, the seeds
#   ... gpu.sh measure                  # the sample's SymOpt and batched seeding (Newton compiling beside), the
#                                       # sweep, seeding all variants (SEED_ALL_S seconds, SEED_GROUP objects a
#                                       # batch), SymOpt on the seeds (SEEDS_SYMOPT_S seconds, default 420)
#   bash benchmarks/gpu.sh collect 540      # wait up to 540 s, then pack $RES into $OUT/res.tgz
#   bash benchmarks/gpu.sh STAGE            # one stage (see the functions below)
#   ... gpu.sh learn                    # the sample's SymOpt, then the demo variants seeded, paired, labelled,
#                                       # split, and Dir2Grasp trained (D2G_MIN) and predicted on them (learn_scale)
#   ... gpu.sh d2g_only                 # bench_step (STEP=0: not; SAMPLE=1: and the sample's SymOpt), then
#                                       # Dir2Grasp (3 variants) on data made elsewhere (see d2g_scale)
#   ... gpu.sh pairs_only               # SymOpt and the part labels of seeds made elsewhere (SEEDS_IN=DIR)
#   ... gpu.sh learned_only                 # Text2Dir / Dir2Grasp alone, on SymOpt data in .runs/symopt
#                                           # (and .runs/sem, labels), e.g. made on the CPU:
#   python -m dhagrasp_warp.symopt --device cpu --batch-size 4096 --out .runs/symopt --no-progress
#   python -m dhagrasp_warp.labels .runs/symopt .runs/sem --device cpu --quiet
# SPLIT=DIR: `learned` trains on DIR/train.txt's objects and tests on DIR/test.txt's (default: variants 000/001, 002).
# D2G_MIN / T2D_MIN: training minutes of each Dir2Grasp variant / of Text2Dir (default 8 / 4);
# TTA_STEPS: test-time adaptation steps of the predict stages (default: the CLI's);
# EVAL=0 leaves out `learned`'s evaluate runs (collect brings the predicted datasets back in preds.tgz).
# DGN_SOURCES / DGN_GRASPS / DEMO_GRASPS / ABL_SOURCES / ABL_GRASPS / MJC_GRASPS: sizes of the `fidelity`
# chain (see fidelity()); ABLATION=0 leaves its ablation SymOpt runs and rows out, ACT=0 the rows with
# actuator-limited drives, DEMO=0 the 27 demo objects.
#
# DEADLINE=S: no stage runs past S seconds after the chain started (each stage's limit shortened to fit;
# a stage with under 30 s left is skipped), for a device budget that is short.
# `all` and `fidelity` run in the background so that they outlive a shell session; `collect`
# brings back what is finished so far. Timed stages run one at a time; untimed ones overlap.
# SMOKE=1 runs every stage on the CPU with tiny sizes (checks this script, not the numbers).
# Seen on 2026-12-13: the cold Newton compile takes ~4.5 min on a fresh machine; the SymOpt and
# seeding stages ~2 min each; the `all` chain 23 min on one H100.
set -uo pipefail
export PYTHONUNBUFFERED=1 PYTHONSAFEPATH=1  # -m must import the installed package, not ./dhagrasp_warp
RES=${RES:-/tmp/res}; DGN=${DGN:-.dgn}; RUNS=${RUNS:-/tmp/runs}; D2G_MIN=${D2G_MIN:-8}; T2D_MIN=${T2D_MIN:-4}
EVAL=${EVAL:-1}; ABLATION=${ABLATION:-1}   # ABLATION=0: the fidelity chain without the ablation rows
mkdir -p "$RES" "$RUNS"
if [ -n "${SMOKE:-}" ]; then
  DEV=cpu; S=1
else
  DEV=cuda; S=0
fi
pick() { if [ "$S" = 1 ]; then echo "$2"; else echo "$1"; fi; }   # pick GPU_VALUE SMOKE_VALUE
log() { echo "[$(date +%T)] $*" | tee -a "$RES/log.txt"; }
stage() {  # stage NAME SECONDS CMD... : run with a time limit, log its end, never stop the chain
  local name=$1 limit=$2 left=$(( ${DEADLINE:-100000} - SECONDS )); shift 2
  if [ "$left" -lt 30 ]; then log "skip $name (DEADLINE)"; return; fi
  [ "$left" -lt "$limit" ] && limit=$left
  log "start $name"
  timeout "$limit" "$@" >"$RES/$name.txt" 2>&1
  log "end $name rc=$?"
}
CATS=$(pick "USBstick bottle flashlight hammer headphones knife lightbulb lock pistol" "bottle")
TRAIN=$(for c in $CATS; do printf 'demo-%s-000 demo-%s-001 ' $c $c; done)
HELD=$(for c in $CATS; do printf 'demo-%s-002 ' $c; done)
if [ -n "${SPLIT:-}" ]; then   # a split by object (python -m dhagrasp_warp.splits): its train.txt / test.txt
  TRAIN=$(tr '\n' ' ' <"$SPLIT/train.txt"); HELD=$(tr '\n' ' ' <"$SPLIT/test.txt")
fi

import_dgn() {  # import_dgn [OUT]: DGN's DexGraspNet files as a dataset (default $RUNS/dgn_import)
  stage import_dgn 300 python -m dhagrasp_warp.dataset import "$DGN/dataset" --meshes "$DGN/meshdata" \
    --format dexgraspnet --trust-pickle --out "${1:-$RUNS/dgn_import}"
}

symopt_bench() {  # the issue's setting (200 sources that pass the filter), then the real sample
  stage bench_symopt_demo "$(pick 300 400)" python benchmarks/bench_symopt.py --device $DEV --objects 1 \
    --sources $(pick 200 6) --no-grids-baseline
  stage bench_symopt_dgn "$(pick 150 400)" python benchmarks/bench_symopt.py --device $DEV \
    --dexgraspnet "$DGN/dataset" "$DGN/meshdata" --objects 4 --sources $(pick 100 6) --cpu-sources 6
}
stage_symopt_dgn() {
  stage symopt_dgn "$(pick 150 400)" python -m dhagrasp_warp.symopt --grasps "$DGN/dataset" --meshes "$DGN/meshdata" \
    --trust-pickle --device $DEV --batch-size 4096 --out "$RUNS/dgn_symopt" --no-progress --max-sources $(pick 100 4)
}
stage_symopt_demo() {
  stage symopt_demo "$(pick 240 400)" python -m dhagrasp_warp.symopt --device $DEV --batch-size 4096 \
    --out "$RUNS/symopt" --no-progress $(pick "" "--objects demo-bottle-000 demo-bottle-001 demo-bottle-002 --max-sources 4")
}
seed_bench() {
  stage bench_seed "$(pick 200 300)" python benchmarks/bench_seed.py --device $DEV --batch $(pick 512 8) \
    --objects demo-bottle-000 --runs $(pick adam:300,anneal:6000 adam:20)
}
kernel_bench() {
  stage bench_kernels "$(pick 150 300)" python benchmarks/bench_kernels.py --device $DEV $(pick "" "--proposals 2 --subdivisions 2 --repeat 1")
}
validate_bench() {
  stage bench_validate "$(pick 420 300)" python benchmarks/bench_validate.py --device $DEV \
    --worlds $(pick 576,2304 12) --mujoco-c-trials $(pick 72 6) $(pick "" "--duration 0.05")
}
learned() {  # Text2Dir and Dir2Grasp on the demo SymOpt data: train on variants 000/001, test on 002
  local m=$(pick $T2D_MIN 0.05) m2=$(pick $D2G_MIN 0.05) d=$RUNS/symopt
  local lim=$(pick $((D2G_MIN * 60 + 180)) 300)
  [ -d "$RUNS/sem" ] || stage labels 240 python -m dhagrasp_warp.labels "$d" "$RUNS/sem" --device $DEV --quiet
  stage train_t2d $(pick $((T2D_MIN * 60 + 160)) 300) python -m dhagrasp_warp.text2dir train "$RUNS/sem" --out "$RES/t2d" --device $DEV \
    --epochs 2000 --max-minutes $m --codes $TRAIN --quiet &
  stage train_d2g $lim python -m dhagrasp_warp.dir2grasp train "$d" --out "$RES/d2g.pt" --device $DEV \
    --epochs 2000 --max-minutes $m2 --objects $TRAIN &
  stage train_d2g_notau $lim python -m dhagrasp_warp.dir2grasp train "$d" --out "$RES/d2g_notau.pt" \
    --device $DEV --epochs 2000 --max-minutes $m2 --objects $TRAIN --no-translation-scaling &
  wait
  stage predict_t2d 200 python -m dhagrasp_warp.text2dir predict "$RUNS/sem" --checkpoint "$RES/t2d" \
    --out "$RUNS/t2d_pred" --codes $HELD --device $DEV &
  # Dir2Grasp on the labelled grasps (their part labels ride along, for grasp_s / grasp_d)
  stage predict_d2g 300 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" --dir2grasp "$RES/d2g.pt" \
    --out "$RUNS/d2g_tta" --objects $HELD --device $DEV &
  stage predict_d2g_notta 200 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" --dir2grasp "$RES/d2g.pt" \
    --out "$RUNS/d2g_notta" --objects $HELD --device $DEV --no-tta &
  stage predict_d2g_notau 300 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" --dir2grasp "$RES/d2g_notau.pt" \
    --out "$RUNS/d2g_notau" --objects $HELD --device $DEV &
  stage predict_d2g_notau_notta 200 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" \
    --dir2grasp "$RES/d2g_notau.pt" --out "$RUNS/d2g_notau_notta" --objects $HELD --device $DEV --no-tta &
  wait
  stage predict_full 300 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" --dir2grasp "$RES/d2g.pt" \
    --out "$RUNS/full" --objects $HELD --device $DEV --directions-from "$RUNS/t2d_pred"   # text -> grasp
  [ "$EVAL" = 1 ] || return 0   # EVAL=0: score the predictions elsewhere (collect brings them back)
  for p in t2d_pred d2g_tta d2g_notta d2g_notau d2g_notau_notta full symopt; do
    stage "eval_$p" 300 python -m dhagrasp_warp.evaluate "$RUNS/$p" --out "$RES/eval_$p" --device $DEV \
      --codes $HELD --max-grasps $(pick 30 4) --quiet &
  done
  wait
  python benchmarks/table3.py "SymOpt data (the targets)=$RES/eval_symopt" "Dir2Grasp, no TTA=$RES/eval_d2g_notta" \
    "Dir2Grasp + TTA=$RES/eval_d2g_tta" "no translation scaling, no TTA=$RES/eval_d2g_notau_notta" \
    "no translation scaling + TTA=$RES/eval_d2g_notau" "Text2Dir -> Dir2Grasp + TTA=$RES/eval_full" \
    "Text2Dir's directions, SymOpt grasps=$RES/eval_t2d_pred" >"$RES/table3.md" 2>&1
}
d2g_scale() {  # Dir2Grasp on SymOpt data made elsewhere: $RUNS/sem_symopt (training, D2G_TRAIN: a file of codes),
  # $RUNS/sem (the labelled grasps of the held-out objects, $HELD) and $RUNS/t2d_pred (Text2Dir's directions for them)
  local m=$(pick $D2G_MIN 0.05) lim=$(pick $((D2G_MIN * 60 + 180)) 300) train=$(tr '\n' ' ' <"${D2G_TRAIN:-/dev/null}")
  [ -n "$train" ] || train=$TRAIN
  for v in ${D2G_VARIANTS:-d2g: d2g_notau:--no-translation-scaling d2g_nomaps:--no-maps}; do
    stage "train_${v%%:*}" $lim python -m dhagrasp_warp.dir2grasp train "$RUNS/sem_symopt" --out "$RES/${v%%:*}.pt" \
      --device $DEV --epochs 2000 --max-minutes $m --objects $train --val-fraction ${VAL_FRACTION:-0.1} ${v#*:} &
  done
  wait
  for v in d2g_tta:d2g: d2g_notta:d2g:--no-tta d2g_notau:d2g_notau: d2g_notau_notta:d2g_notau:--no-tta d2g_nomaps:d2g_nomaps:; do
    IFS=: read -r out ckpt flag <<<"$v"
    [ -e "$RES/$ckpt.pt" ] || continue
    stage "predict_$out" 600 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" --dir2grasp "$RES/$ckpt.pt" \
      --out "$RUNS/$out" --objects $HELD --device $DEV $flag ${TTA_STEPS:+--tta-steps $TTA_STEPS} &
  done
  [ -d "$RUNS/t2d_pred" ] && stage predict_full 600 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" --dir2grasp "$RES/d2g.pt" \
    --out "$RUNS/full" --objects $HELD --device $DEV --directions-from "$RUNS/t2d_pred" ${TTA_STEPS:+--tta-steps $TTA_STEPS} &   # text -> grasp
  [ -d "$RUNS/t2d_pred" ] && stage predict_full_notta 600 python -m dhagrasp_warp.dir2grasp predict "$RUNS/sem" --dir2grasp "$RES/d2g.pt" \
    --out "$RUNS/d2g_full_notta" --objects $HELD --device $DEV --directions-from "$RUNS/t2d_pred" --no-tta &
  wait
}
table2() {  # Table II: the friction sweep on the SymOpt datasets (untimed)
  stage validate_dgn "$(pick 400 300)" python -m dhagrasp_warp.validate "$RUNS/dgn_symopt" --device $DEV \
    --out "$RES/validate_dgn" --limit $(pick 100 1) $(pick "" "--duration 0.05")
  stage validate_demo "$(pick 400 300)" python -m dhagrasp_warp.validate "$RUNS/symopt" --device $DEV \
    --out "$RES/validate_demo" --limit $(pick 12 1) $(pick "" "--duration 0.05")
}

fidelity() {  # Table II of the fidelity work: the contact rule, agreement, baselines, ablation rows, actuators
  # (160 sources an object: at the balance's ~9 % yield, 400+ kept DexGraspNet pairs; 200 of each validated)
  local n=$(pick ${DGN_SOURCES:-160} 6) g=$(pick ${DEMO_GRASPS:-15} 1) v=$(pick ${DGN_GRASPS:-200} 1)
  local an=$(pick ${ABL_SOURCES:-40} 3) a=$(pick ${ABL_GRASPS:-25} 1) m=$(pick ${MJC_GRASPS:-50} 1)
  local dur=$(pick "" "--duration 0.05") demo=$(pick "" "--objects demo-bottle-000 --max-sources 4")
  local dgn=$RUNS/dgn_import V="python -m dhagrasp_warp.validate" S="python -m dhagrasp_warp.symopt"
  # DexGraspNet's .npy into the project's format once, so that --sources can read the single-hand sources
  import_dgn "$dgn"
  stage warm_newton 900 $V "$dgn" --device $DEV --max-grasps 1 --friction 1.0 --out "$RUNS/warm" $dur &
  local warm=$!
  stage symopt_dgn 900 $S --grasps "$dgn" --device $DEV --batch-size 4096 --max-sources $n --out "$RUNS/dgn" \
    --no-progress --stream-objects 4
  [ "${DEMO:-1}" = 1 ] && stage symopt_demo 900 $S --device $DEV --batch-size 4096 --out "$RUNS/demo" --no-progress --stream-objects 27 $demo
  # CPU (MuJoCo C on every core) beside the GPU: the agreement trials and the single-hand baselines
  ( stage v_dgn_mjc 1500 $V "$RUNS/dgn" --backend mujoco-c --max-grasps $m --out "$RES/v_dgn_mjc" $dur
    stage v_dgn_src_mjc 900 $V "$RUNS/dgn" --backend mujoco-c --max-grasps $a --sources --out "$RES/v_dgn_src_mjc" $dur
    [ "${DEMO:-1}" = 1 ] && stage v_demo_src_mjc 900 $V "$RUNS/demo" --backend mujoco-c --max-grasps $(pick 4 1) --sources --out "$RES/v_demo_src_mjc" $dur ) &
  local cpu=$!
  if [ "$ABLATION" = 1 ]; then   # the ablation on fewer sources: paper E; + full check; + contact term; + contact rule;
    # + the balance (the default); + the rule kept during the optimisation (--hold-contact)
    local base="--grasps $dgn --device $DEV --batch-size 4096 --max-sources $an --no-progress --stream-objects 4"
    local nb="--balance-friction 0"
    stage symopt_abl_paper 600 $S $base --out "$RUNS/abl_paper" --energy paper --no-full-check --no-contact-rule $nb
    stage symopt_abl_full 600 $S $base --out "$RUNS/abl_full" --energy paper --no-contact-rule $nb
    stage symopt_abl_dis 600 $S $base --out "$RUNS/abl_dis" --no-contact-rule $nb
    stage symopt_abl_rule 600 $S $base --out "$RUNS/abl_rule" $nb
    stage symopt_abl_bal 600 $S $base --out "$RUNS/abl_bal"
    stage symopt_abl_hold 600 $S $base --out "$RUNS/abl_hold" --hold-contact
  fi
  wait $warm
  stage v_dgn 900 $V "$RUNS/dgn" --device $DEV --max-grasps $v --out "$RES/v_dgn" $dur
  python benchmarks/projection.py "$RUNS/dgn" "$RES/v_dgn" >"$RES/projection.txt" 2>&1
  [ "${DEMO:-1}" = 1 ] && stage v_demo 900 $V "$RUNS/demo" --device $DEV --max-grasps $g --out "$RES/v_demo" $dur
  if [ "$ABLATION" = 1 ]; then   # without squeeze (grasp targets) for the first three; the last with and without
    for r in paper full dis rule bal; do
      stage v_abl_$r 600 $V "$RUNS/abl_$r" --device $DEV --max-grasps $a --grasp-targets --out "$RES/v_abl_$r" $dur
    done
    stage v_abl_rule_sq 600 $V "$RUNS/abl_rule" --device $DEV --max-grasps $a --out "$RES/v_abl_rule_sq" $dur
    stage v_abl_bal_sq 600 $V "$RUNS/abl_bal" --device $DEV --max-grasps $a --out "$RES/v_abl_bal_sq" $dur
    stage v_abl_dis_sq 600 $V "$RUNS/abl_dis" --device $DEV --max-grasps $a --out "$RES/v_abl_dis_sq" $dur
    stage v_abl_hold_sq 600 $V "$RUNS/abl_hold" --device $DEV --max-grasps $a --out "$RES/v_abl_hold_sq" $dur
  fi
  [ "${ACT:-1}" = 1 ] && stage v_dgn_act 900 $V "$RUNS/dgn" --device $DEV --max-grasps $v --drive-limit actuator --out "$RES/v_dgn_act" $dur
  wait $cpu
  python benchmarks/agreement.py "$RES/v_dgn" "$RES/v_dgn_mjc" >"$RES/agreement_dgn.txt" 2>&1
  for d in dgn demo abl_paper abl_full abl_dis abl_rule abl_bal abl_hold; do cp "$RUNS/$d/manifest.json" "$RES/manifest_$d.json" 2>/dev/null; done
}

profile_symopt() {  # where SymOpt's wall time goes on this card: a short warm-up (kernels compiled), then the
  # sample's SymOpt (DGN_SOURCES) and the 27 demo objects under cProfile, each profile summarised by profile_summary.py
  if [ "${PROFILE_DGN:-1}" = 1 ]; then   # PROFILE_DGN=0: the demo set's profile alone (its kernels compiled in it)
    import_dgn
    stage warm_dgn 400 python -m dhagrasp_warp.symopt --grasps "$RUNS/dgn_import" --device $DEV --batch-size 4096 \
      --max-sources $(pick 12 4) --out "$RUNS/dgn_warm" --no-progress --stream-objects 4
    stage profile_dgn 600 python -m cProfile -o "$RES/profile_dgn.prof" -m dhagrasp_warp.symopt --grasps "$RUNS/dgn_import" \
      --device $DEV --batch-size 4096 --max-sources $(pick ${DGN_SOURCES:-130} 6) --out "$RUNS/dgn" --no-progress \
      --stream-objects 4 ${SYMOPT_ARGS:-}
    python benchmarks/profile_summary.py "$RES/profile_dgn.prof" >"$RES/profile_dgn_summary.txt" 2>&1
    cp "$RUNS/dgn/manifest.json" "$RES/profile_dgn_manifest.json" 2>/dev/null
  fi
  [ "${DEMO:-1}" = 1 ] || return 0
  stage profile_demo 600 python -m cProfile -o "$RES/profile_demo.prof" -m dhagrasp_warp.symopt --device $DEV \
    --batch-size 4096 --out "$RUNS/demo" --no-progress --stream-objects 27 --max-sources $(pick 10 5) \
    $(pick "" "--objects demo-bottle-000") ${SYMOPT_ARGS:-}
  python benchmarks/profile_summary.py "$RES/profile_demo.prof" >"$RES/profile_demo_summary.txt" 2>&1
  cp "$RUNS/demo/manifest.json" "$RES/profile_demo_manifest.json" 2>/dev/null
}

ab_symopt() {  # the sample's (DGN_SOURCES) and the demo set's SymOpt by an earlier version of the package (BASE_SITE: a
  # folder it is installed in, `pip install --no-deps --target DIR OLD_CHECKOUT`) and by this one, one after the other
  # on this machine, AB_ROUNDS times; compare_datasets.py on each pair of outputs; bench_step's sync check and profile
  [ -n "${BASE_SITE:-}" ] || { log "ab_symopt needs BASE_SITE"; return; }
  local SY="python -m dhagrasp_warp.symopt --device $DEV --batch-size 4096 --no-progress" B="env PYTHONPATH=$BASE_SITE:${PYTHONPATH:-}"
  import_dgn
  stage warm_dgn 400 $SY --grasps "$RUNS/dgn_import" --max-sources $(pick 12 4) --out "$RUNS/dgn_warm" --stream-objects 4
  [ -n "${BASE_SITE:-}" ] && [ "${WARM_BASE:-1}" = 1 ] && stage warm_dgn_base 400 $B $SY --grasps "$RUNS/dgn_import" --max-sources $(pick 12 4) --out "$RUNS/dgn_warm_base" \
    --stream-objects 4   # the earlier version's kernels compiled too, if they differ (WARM_BASE=0: they do not)
  for v in $([ "${AB_STEP:-1}" = 1 ] && echo base new); do   # SymOpt's step on the sample's pairs (bench_step) by each
    local run=""; [ $v = base ] && run=$B   # version (AB_STEP=0: not)
    stage ab_step_$v 300 $run python benchmarks/bench_step.py --device $DEV --dexgraspnet "$DGN/dataset" "$DGN/meshdata" \
      --pairs $(pick 4096 16) --repeat $(pick 20 1) --warm-steps $(pick 20 2)
  done
  for r in $(seq 1 "${AB_ROUNDS:-1}"); do
    for v in base new; do
      local run=$SY; [ $v = base ] && run="$B $SY"
      stage ab_dgn_${v}_$r 600 $run --grasps "$RUNS/dgn_import" --max-sources $(pick ${DGN_SOURCES:-130} 6) \
        --out "$RUNS/ab_dgn_${v}_$r" --stream-objects 4
      cp "$RUNS/ab_dgn_${v}_$r/manifest.json" "$RES/ab_dgn_${v}_${r}_manifest.json" 2>/dev/null
    done
    python benchmarks/compare_datasets.py "$RUNS/ab_dgn_base_$r" "$RUNS/ab_dgn_new_$r" >"$RES/ab_dgn_compare_$r.txt" 2>&1
    [ "${DEMO:-1}" = 1 ] || continue
    for v in base new; do
      local run=$SY; [ $v = base ] && run="$B $SY"
      stage ab_demo_${v}_$r 600 $run --out "$RUNS/ab_demo_${v}_$r" --stream-objects 27 --max-sources $(pick 10 5) \
        $(pick "" "--objects demo-bottle-000")
      cp "$RUNS/ab_demo_${v}_$r/manifest.json" "$RES/ab_demo_${v}_${r}_manifest.json" 2>/dev/null
    done
    python benchmarks/compare_datasets.py "$RUNS/ab_demo_base_$r" "$RUNS/ab_demo_new_$r" >"$RES/ab_demo_compare_$r.txt" 2>&1
  done
  if [ "${AB_ROUNDS:-1}" -ge 2 ]; then   # run to run, each version against itself (the same bits where deterministic)
    for v in base new; do
      python benchmarks/compare_datasets.py "$RUNS/ab_dgn_${v}_1" "$RUNS/ab_dgn_${v}_2" >"$RES/ab_dgn_${v}_rerun.txt" 2>&1
      [ "${DEMO:-1}" = 1 ] && python benchmarks/compare_datasets.py "$RUNS/ab_demo_${v}_1" "$RUNS/ab_demo_${v}_2" \
        >"$RES/ab_demo_${v}_rerun.txt" 2>&1
    done
  fi
  [ "${DET:-0}" = 1 ] && determinism
  # the full check with and without pruning by the pair's deepest so far: the demo's deep start pairs, then kept pairs
  [ "${FULL_CHECKS:-1}" = 1 ] && stage full_check_start 300 python benchmarks/bench_full_check.py --device $DEV --pairs $(pick 1024 4)
  [ "${FULL_CHECKS:-1}" = 1 ] && stage full_check_kept 300 python benchmarks/bench_full_check.py --device $DEV --pairs $(pick 1024 4) \
    --dataset "$RUNS/ab_dgn_new_1"
  [ "$S" = 1 ] || [ "${PROFILE:-1}" = 0 ] && return 0   # (SMOKE: no CUDA for the two below; PROFILE=0: not wanted)
  stage sync_check 300 python benchmarks/bench_step.py --device $DEV --dexgraspnet "$DGN/dataset" "$DGN/meshdata" --sync-check
  step_profile 4096
}

determinism() {  # DET=1: the sample's SymOpt twice more with torch's deterministic algorithms (warn_only: the warnings
  # name the ops that have none; CUBLAS_WORKSPACE_CONFIG as torch asks), each run against the other
  local run="import sys, runpy, torch; torch.use_deterministic_algorithms(True, warn_only=True); \
sys.argv[0] = 'symopt'; runpy.run_module('dhagrasp_warp.symopt', run_name='__main__')"
  for r in 1 2; do
    stage det_dgn_$r 600 env CUBLAS_WORKSPACE_CONFIG=:4096:8 python -W once -c "$run" --device $DEV --batch-size 4096 \
      --no-progress --grasps "$RUNS/dgn_import" --max-sources $(pick ${DGN_SOURCES:-130} 6) --out "$RUNS/det_dgn_$r" \
      --stream-objects 4
    cp "$RUNS/det_dgn_$r/manifest.json" "$RES/det_dgn_${r}_manifest.json" 2>/dev/null
  done
  python benchmarks/compare_datasets.py "$RUNS/det_dgn_1" "$RUNS/det_dgn_2" >"$RES/det_dgn_rerun.txt" 2>&1
}

stream_vs_objects() {  # the sample's SymOpt as one stream of its 4 objects and object by object (--stream-objects 1),
  # compared pair by pair (the issue's "same kept pairs" between the batched and the per-object path)
  local SY="python -m dhagrasp_warp.symopt --device $DEV --batch-size 4096 --no-progress --grasps $RUNS/dgn_import"
  import_dgn
  stage warm_dgn 400 $SY --max-sources $(pick 12 4) --out "$RUNS/dgn_warm" --stream-objects 4
  for k in 4 1; do
    stage sv_dgn_$k 600 $SY --max-sources $(pick ${DGN_SOURCES:-130} 6) --out "$RUNS/sv_dgn_$k" --stream-objects $k
    cp "$RUNS/sv_dgn_$k/manifest.json" "$RES/sv_dgn_${k}_manifest.json" 2>/dev/null
  done
  python benchmarks/compare_datasets.py "$RUNS/sv_dgn_4" "$RUNS/sv_dgn_1" >"$RES/sv_dgn_compare.txt" 2>&1
}

invariance_bench() {  # bench_invariance (a pair's step alone, in 32, 256 and 4,096 pairs of the sample) by each version
  # (BASE_SITE: the earlier one, where given)
  for v in base new; do
    local run=""; [ $v = base ] && { [ -n "${BASE_SITE:-}" ] || continue; run="env PYTHONPATH=$BASE_SITE:${PYTHONPATH:-}"; }
    stage inv_$v 300 $run python benchmarks/bench_invariance.py --device $DEV --dexgraspnet "$DGN/dataset" "$DGN/meshdata" \
      --pairs $(pick 4096 16)
  done
}

symopt_real() { symopt_sample; symopt_demo_set; }   # the throughput issue's job: the real sample, then the 27 demo objects

symopt_sample() {  # SymOpt on the real sample, its 4 objects in one stream
  import_dgn
  stage symopt_dgn 900 python -m dhagrasp_warp.symopt --grasps "$RUNS/dgn_import" --device $DEV --batch-size 4096 \
    --max-sources $(pick ${DGN_SOURCES:-130} 6) --out "$RUNS/dgn" --no-progress --stream-objects 4
}

step_bench() {  # SymOpt's step on real pairs, with and without the box tests before the mesh queries
  stage bench_step "$(pick 200 200)" python benchmarks/bench_step.py --device $DEV --pairs $(pick 4096 16) \
    --objects 9 --repeat $(pick 20 1) --warm-steps $(pick 20 2)
  [ -d "$DGN" ] && stage bench_step_dgn "$(pick 200 200)" python benchmarks/bench_step.py --device $DEV \
    --pairs $(pick 4096 16) --dexgraspnet "$DGN/dataset" "$DGN/meshdata" --repeat $(pick 20 1) --warm-steps $(pick 20 2)
}

step_graph() {  # SymOpt's step captured as one CUDA graph against the eager step (bench_step --graph) at 64 and
  # 4,096 pairs of DGN's objects (else the demo objects'): how much of the step's floor is launch latency
  [ "$S" = 1 ] && return 0   # (SMOKE: CUDA graphs need CUDA)
  local src=""
  [ -d "$DGN" ] && src="--dexgraspnet $DGN/dataset $DGN/meshdata"
  for part in ${GRAPH_PARTS-order phh pho}; do   # its pieces first, each in its own process: which one stops a capture
    stage step_graph_$part 150 python benchmarks/bench_step.py --device $DEV --pairs 1024 $src --graph --graph-part $part
  done
  for n in 64 4096; do
    stage step_graph_$n 200 python benchmarks/bench_step.py --device $DEV --pairs $n $src --graph
  done
}

stream_ab() {  # SymOpt's step by an earlier version (BASE_SITE, installed apart) and this one at 64 and 4,096 of DGN's
  # pairs (AB_PAIRS), one after the other on this machine (the warp_stream wrappers kept a torch stream, not made per
  # launch)
  [ -n "${BASE_SITE:-}" ] || { log "stream_ab needs BASE_SITE"; return; }
  local B="env PYTHONPATH=$BASE_SITE:${PYTHONPATH:-}"
  for n in ${AB_PAIRS:-64 4096}; do
    for v in base new; do
      local run=""; [ $v = base ] && run=$B
      stage step_${v}_$n 200 $run python benchmarks/bench_step.py --device $DEV --dexgraspnet "$DGN/dataset" \
        "$DGN/meshdata" --pairs $(pick $n 16) --repeat $(pick 20 1) --warm-steps $(pick 20 2)
    done
  done
}

step_grids() {  # SymOpt's step on 4,096 of DGN's pairs with the objects' grids of 32 to 256 nodes (bench_step
  # --object-grids, one process, 32 the baseline; E and its gradient compared bit for bit)
  stage step_grids 300 python benchmarks/bench_step.py --device $DEV --dexgraspnet "$DGN/dataset" "$DGN/meshdata" \
    --pairs $(pick 4096 16) --repeat $(pick 20 1) --warm-steps $(pick 20 2) --object-grids $(pick 32,64,128,256 32,64)
  step_hand_grids
}

step_hand_grids() {  # SymOpt's step on 4,096 of DGN's pairs with the hand links' grids of 1 mm (CUDA's default) and
  # 0.5 mm, a process each (bench_step prints the hands' SDF build seconds too)
  for h in $(pick "0.001 0.0005" "0.002"); do
    stage step_hand_grid_$h 300 python benchmarks/bench_step.py --device $DEV --dexgraspnet "$DGN/dataset" \
      "$DGN/meshdata" --pairs $(pick 4096 16) --repeat $(pick 20 1) --warm-steps $(pick 20 2) --hand-grid $h
  done
}

hand_cli() {  # the sample with every source (DGN_SOURCES), then the demo set (DEMO=0: not), by the CLI: BASE_SITE's
  # version (installed apart; unset: not run), this one, this one with --hand-grid 0.5, and this one again (the
  # baseline after), each compared with this one's first (compare_datasets.py: the same pairs, bit for bit, expected);
  # bench_balance on the sample's kept pairs between the two jobs (the sample's runs first: the device time may end
  # before the demo set's)
  local SY="python -m dhagrasp_warp.symopt --device $DEV --batch-size 4096 --no-progress" B="env PYTHONPATH=${BASE_SITE:-}:${PYTHONPATH:-}"
  local runs="new half again"; [ -n "${BASE_SITE:-}" ] && runs="base $runs"
  local run job args
  import_dgn
  stage warm_dgn 400 $SY --grasps "$RUNS/dgn_import" --max-sources $(pick 12 4) --out "$RUNS/dgn_warm" --stream-objects 4
  [ -n "${BASE_SITE:-}" ] && [ "${WARM_BASE:-1}" = 1 ] && stage warm_dgn_base 400 $B $SY --grasps "$RUNS/dgn_import" --max-sources $(pick 12 4) \
    --out "$RUNS/dgn_warm_base" --stream-objects 4   # WARM_BASE=0: the versions' kernels are the same (compiled once)
  for job in dgn demo; do
    [ $job = demo ] && [ "${DEMO:-1}" != 1 ] && continue
    [ $job = demo ] && stage bench_balance 300 python benchmarks/bench_balance.py "$RUNS/bh_dgn_new" --max-pairs $(pick 400 10)
    if [ $job = dgn ]; then
      args="--grasps $RUNS/dgn_import --max-sources $(pick ${DGN_SOURCES:-1000} 6) --stream-objects 4"
    else
      args="--stream-objects 27 --max-sources $(pick 10 5) $(pick "" "--objects demo-bottle-000")"
    fi
    for run in $runs; do
      case $run in
        base) stage bh_${job}_$run 600 $B $SY $args --out "$RUNS/bh_${job}_$run" ;;
        half) stage bh_${job}_$run 600 $SY $args --out "$RUNS/bh_${job}_$run" --hand-grid $(pick 0.5 3) ;;
        *) stage bh_${job}_$run 600 $SY $args --out "$RUNS/bh_${job}_$run" ;;
      esac
      cp "$RUNS/bh_${job}_$run/manifest.json" "$RES/bh_${job}_${run}_manifest.json" 2>/dev/null
    done
    for run in ${runs/new /}; do
      python benchmarks/compare_datasets.py "$RUNS/bh_${job}_new" "$RUNS/bh_${job}_$run" \
        >"$RES/bh_${job}_${run}_compare.txt" 2>&1
    done
  done
}

step_profile() {  # step_profile N...: where a step of N of DGN's pairs goes (torch.profiler at the start poses and
  # after 20 steps: the kernels' GPU time against the wall, kernel launches a step)
  [ "$S" = 1 ] && return 0   # (SMOKE: the profile needs CUDA)
  for n in "$@"; do
    stage step_profile_$n 200 python benchmarks/bench_step.py --device $DEV --pairs $n --dexgraspnet "$DGN/dataset" \
      "$DGN/meshdata" --profile --warm-steps 20
  done
}

step_sizes() {  # SymOpt's step at batches of 64 to 4,096 of the sample's pairs: where a step stops being latency
  # (wall against pairs), and a profile (GPU busy share, kernel launches a step) of a small batch and a full one
  for n in $(pick "64 256 1024 4096" "4 16"); do
    stage step_$n 200 python benchmarks/bench_step.py --device $DEV --pairs $n --dexgraspnet "$DGN/dataset" \
      "$DGN/meshdata" --repeat $(pick 20 1) --warm-steps $(pick 20 2)
  done
  python benchmarks/plot_steps.py "$RES" --out "$RES/symopt-step.png" --title "$(cut -d, -f1 "$RES/gpu.txt"), $(date +%F)" \
    >"$RES/plot_steps.txt" 2>&1
  step_profile 256 4096
}

full_grids() {  # the full check's object grid at 1/64, 1/128 and 1/256 of the box diagonal (bench_full_check), on
  # the demo bottle's start pairs and on the kept pairs of each object of a dataset (GRID_DATA, default .runs/grids)
  stage full_grids_demo 200 python benchmarks/bench_full_check.py --device $DEV --pairs $(pick 1024 4) \
    --object-grids 64,128,256
  stage full_stop_demo 200 python benchmarks/bench_full_check.py --device $DEV --pairs $(pick 1024 4) --stop-above 1.5
  local data=${GRID_DATA:-.runs/grids} code
  [ -d "$data" ] || return 0
  for code in $(python -c "import sys; from dhagrasp_warp.store import Dataset; d = Dataset(sys.argv[1]); \
print(' '.join(c for c in d.codes if d.entry(c).get('kept', 0) > 0))" "$data"); do
    stage "full_grids_${code:0:12}" 200 python benchmarks/bench_full_check.py --device $DEV --pairs $(pick 1024 4) \
      --dataset "$data" --object "$code" --object-grids 64,128,256
  done
}

symopt_demo_set() {  # SymOpt on the 27 demo objects in one stream
  stage symopt_demo 600 python -m dhagrasp_warp.symopt --device $DEV --batch-size 4096 --out "$RUNS/demo" \
    --no-progress --stream-objects 27 --max-sources $(pick 10 5) $(pick "" "--objects demo-bottle-000")
}

seed_scale() { seed_scale_seeds; seed_scale_symopt; }   # seeding at scale, then SymOpt on those seeds

seed_scale_seeds() { seed_batched_bench; seed_all; }   # seeding many objects in one batch, then all the variants

seed_batched_bench() {  # seeding many objects in one batch against one at a time (bench_seed, one process)
  stage bench_seed_batched 600 python benchmarks/bench_seed.py --device $DEV --batch $(pick 32 4) \
    --runs adam:$(pick 300 20) --objects variants:1 --batch-objects 9
}

seed_all() {  # the 9 x SEED_VARIANTS demo variants, SEED_GROUP objects a batch (each group written when done)
  local n=$(pick ${SEED_VARIANTS:-30} 1) small=$(pick "" "--batch 4 --steps 60")
  stage seed_all ${SEED_ALL_S:-900} python -m dhagrasp_warp.seed --demo-variants $n --batch-objects ${SEED_GROUP:-$((9 * n))} \
    --out "$RUNS/seed_all" --device $DEV $small
  cp "$RUNS/seed_all/manifest.json" "$RES/manifest_seed_all.json" 2>/dev/null
}

seed_scale_symopt() {  # SymOpt on them (groups of 30 objects, each group written when done): DualHands-Sem-like data
  stage symopt_seeds ${SEEDS_SYMOPT_S:-420} python -m dhagrasp_warp.symopt --grasps "$RUNS/seed_all" --device $DEV --batch-size 4096 \
    --max-sources $(pick ${SEED_SOURCES:-8} 3) --out "$RUNS/sem_symopt" --no-progress --stream-objects $(pick 30 9) --skip-bad
  cp "$RUNS/sem_symopt/manifest.json" "$RES/manifest_sem_symopt.json" 2>/dev/null
}

symopt_job() {  # bench_symopt --job: per object, the stream, and the stream with a host sync every 8 steps
  stage bench_symopt_job "$(pick 420 400)" python benchmarks/bench_symopt.py --job --device $DEV \
    --dexgraspnet "$DGN/dataset" "$DGN/meshdata" --objects $(pick ${JOB_DEMO:-9} 1) --sources $(pick ${JOB_SOURCES:-40} 3) \
    --batch-size 4096
}

throughput() {  # the throughput issue's benchmarks on the real job, each with its per-object baseline in-process
  local sets="$RUNS/dgn"; [ -d "$RUNS/demo" ] && sets="$sets $RUNS/demo"   # the DexGraspNet sample and the demo set
  stage bench_validate_sweep "$(pick 420 300)" python benchmarks/bench_validate.py --sweep $sets --device $DEV \
    --limit $(pick ${SWEEP_GRASPS:-100} 1) --packs object,objects/serial,objects
  stage bench_validate_worlds "$(pick 420 300)" python benchmarks/bench_validate.py --sweep $sets --device $DEV \
    --limit $(pick ${SWEEP_GRASPS:-100} 1) --packs objects --max-worlds $(pick 16384 72)   # 4x the default's worlds a model
  symopt_job
}

sweep_packs() {  # Table II's sweep of the sample's kept pairs (SWEEP_GRASPS an object): one model per object and
  # scale against models packed across objects, scales and hull counts, at 4,096 and at 16,384 worlds a model,
  # packed with less solver room; then the trace of one step of the first packed model
  local g=$(pick ${SWEEP_GRASPS:-60} 1)
  stage sweep_packs "$(pick 420 300)" python benchmarks/bench_validate.py --sweep "$RUNS/dgn" --device $DEV \
    --limit $g --packs object,objects
  stage sweep_worlds "$(pick 300 300)" python benchmarks/bench_validate.py --sweep "$RUNS/dgn" --device $DEV \
    --limit $g --packs objects --max-worlds $(pick 16384 72)
  # the solver's room: the default 1,024 constraint rows and 256 contacts a world against less (mujoco_warp's
  # kernels span njmax rows a world), the trials that ran out counted
  stage sweep_rooms "$(pick 400 300)" python benchmarks/bench_validate.py --sweep "$RUNS/dgn" --device $DEV \
    --limit $g --packs objects,objects@256:64,objects@160:48
  trace_validate
}

trace_validate() {  # where a step of a full packed model of the sample's kept pairs goes: mujoco_warp's stages and
  # the kernels by GPU time, its iterations, rows and contacts
  stage trace_validate 300 python benchmarks/bench_validate.py --sweep "${TRACE_DATA:-$RUNS/dgn}" --device $DEV \
    --limit $(pick ${SWEEP_GRASPS:-60} 1) --trace $(pick "" "--trace-warm 0.02 --trace-steps 2")
}

validate_levers() {  # the validation step's levers on Table II's sweep of the sample's kept pairs, each against the
  # default settings in the same process (verdicts equal %): the solver's options, then the time step
  local g=$(pick ${SWEEP_GRASPS:-60} 1)
  stage sweep_solver "$(pick 540 300)" python benchmarks/bench_validate.py --sweep "$RUNS/dgn" --device $DEV \
    --limit $g --packs objects,objects+tolerance=1e-6,objects+ls_iterations=10,objects+jacobian=dense,objects+ccd_iterations=12,objects+iterations=20
  stage sweep_steps "$(pick 300 300)" python benchmarks/bench_validate.py --sweep "$RUNS/dgn" --device $DEV \
    --limit $g --packs objects,objects+substeps=12,objects+substeps=10
  contacts_sweep "$RUNS/dgn"
}

contacts_sweep() {  # contacts_sweep DIR: one contact a convex pair (multiccd off: the narrow phase, 59 % of a step,
  # searches less) and the smaller solver room (njmax 256, nconmax 128: mujoco_warp's kernels span njmax rows a
  # world; nconmax 64 overflowed the broad phase on the CPU) against the defaults, the baseline before and after,
  # all pairs of DIR at 4,096 worlds (or SWEEP_GRASPS an object)
  local lim=$(pick "${SWEEP_GRASPS:+--limit $SWEEP_GRASPS}" "--limit 1")
  stage sweep_contacts "$(pick 780 300)" python benchmarks/bench_validate.py --sweep "$1" --device $DEV $lim \
    --packs groups,groups+multiccd=false,groups@256:128,groups
}

real_job_symopt() {  # the sample's SymOpt with every source (its real size: about three batches of 4,096, so the
  # batches stay full), then at 130 sources an object (the size of the earlier figures), on the same machine
  import_dgn
  stage symopt_dgn_all 900 python -m dhagrasp_warp.symopt --grasps "$RUNS/dgn_import" --device $DEV --batch-size 4096 \
    $(pick "" "--max-sources 8") --out "$RUNS/dgn" --no-progress --stream-objects 4
  cp "$RUNS/dgn/manifest.json" "$RES/manifest_dgn_all.json" 2>/dev/null
  stage symopt_dgn_130 900 python -m dhagrasp_warp.symopt --grasps "$RUNS/dgn_import" --device $DEV --batch-size 4096 \
    --max-sources $(pick 130 6) --out "$RUNS/dgn130" --no-progress --stream-objects 4
  cp "$RUNS/dgn130/manifest.json" "$RES/manifest_dgn_130.json" 2>/dev/null
}

stall_sweep() {  # the stall test (--stall-steps, 0 off: the baseline) and the refinement rounds' step count, each
  # swept on the sample with every source (the real job end to end, bench_max_steps --field; one process each)
  local title="$(cut -d, -f1 "$RES/gpu.txt" 2>/dev/null), $(date -u +%F)"
  stage sweep_stall 900 python benchmarks/bench_max_steps.py --device $DEV --dexgraspnet "$DGN/dataset" \
    "$DGN/meshdata" --sources $(pick 1000 6) --field stall_steps --caps $(pick 0,80,60,40 0,3) \
    --plot "$RES/stall_steps.png" --title "$title"
  refine_steps_sweep 50,25,12
}

refine_steps_sweep() {  # refine_steps_sweep CAPS: the refinement rounds' step count swept on the sample with every
  # source (bench_max_steps --field refine_steps; the first value the baseline)
  stage sweep_refine_steps 900 python benchmarks/bench_max_steps.py --device $DEV --dexgraspnet "$DGN/dataset" \
    "$DGN/meshdata" --sources $(pick 1000 6) --field refine_steps --caps $(pick "$1" 50,5)
}

stall_cli() {  # the sample's SymOpt with every source by the CLI, the defaults before and after --stall-steps 60
  # and --stall-steps 60 with every pair in one batch (--batch-size 16384: fewer, larger steps; a pair's trajectory
  # is its own, so the same pairs) (the balance's pool and the host syncs as a user runs it; kept pairs against wall)
  import_dgn
  local name stall batch
  for run in off:0:4096 stall:60:4096 big:60:16384 again:0:4096; do
    IFS=: read -r name stall batch <<<"$run"
    stage symopt_dgn_$name 900 python -m dhagrasp_warp.symopt --grasps "$RUNS/dgn_import" --device $DEV \
      --batch-size $(pick $batch 16) $(pick "" "--max-sources 6") --stream-objects 4 --stall-steps $stall \
      --out "$RUNS/dgn_$name" --no-progress
    cp "$RUNS/dgn_$name/manifest.json" "$RES/manifest_dgn_$name.json" 2>/dev/null
  done
}

real_size_sweep() {  # real_size_sweep DIR: Table II's sweep of DIR's pairs, each object's REPEAT (default 4) times over,
  # so that the (object, scale) groups reach a full DexGraspNet object's size and nearly every model is one group's
  # (a throughput figure; the per-object path, --pack object, as the baseline in the same process)
  local k=$(pick ${REPEAT:-4} 2) lim=$(pick "" "--limit 1")
  stage sweep_real_size "$(pick 1200 300)" python benchmarks/bench_validate.py --sweep "$1" --device $DEV $lim \
    --repeat-grasps $k --packs object,groups
}

full_data() {  # .runs/full_data.tgz into $RUNS/full: fullmix/ (a labelled set's SymOpt pairs merged with an
  # unsegmented pool's, `dataset merge`), sem_train.txt, full_train.txt (those objects and the pool's) and val.txt
  # (the held-out objects of both trainings); before the call that carried it ends
  runs_tgz full_data
}

d2g_full() {  # Dir2Grasp on the labelled set's pairs alone (d2g_sem) and with the unsegmented pool's (d2g_full: the
  # paper's DualHands-Full stage), side by side, D2G_MIN minutes each, the same held-out objects (D2G_SEED: the
  # training seed); predicted elsewhere
  local m=$(pick $D2G_MIN 0.05) lim=$(pick $((D2G_MIN * 60 + 180)) 300) val=$(tr '\n' ' ' <"$RUNS/full/val.txt")
  for v in sem full; do
    stage "train_d2g_$v" $lim python -m dhagrasp_warp.dir2grasp train "$RUNS/full/fullmix" --out "$RES/d2g_$v.pt" \
      --device $DEV --epochs 2000 --max-minutes $m --objects $(tr '\n' ' ' <"$RUNS/full/${v}_train.txt") \
      --val-objects $val ${D2G_SEED:+--seed $D2G_SEED} &
  done
  wait
}

overlap_sweep() {  # Table II's sweep of kept pairs (OVERLAP_DATA, default: the sample's SymOpt run) with each batch built
  # after the last one's result (objects/serial) and while it simulates (objects), then all the kept pairs (the long
  # job, overlapped) and the trace of a step and a build; short passes first compile the kernels of the sweeps'
  # world counts, so that no timed row pays for it
  local data=${OVERLAP_DATA:-$RUNS/dgn} g=$(pick ${SWEEP_GRASPS:-100} 1) all=$(pick "" "--limit 2")
  stage compile_sweep 420 python benchmarks/bench_validate.py --sweep "$data" --device $DEV --limit $g \
    --duration $(pick 0.05 0.01) --packs objects
  stage compile_full 300 python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --duration $(pick 0.05 0.01) --packs objects
  stage overlap_sweep "$(pick 420 300)" python benchmarks/bench_validate.py --sweep "$data" --device $DEV --limit $g \
    --packs objects/serial,objects
  stage overlap_full "$(pick 420 300)" python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --packs objects
  # the (object, scale) groups of at least half a model in models of their own (Newton converts one world of
  # such a model) against every model packed, all kept pairs, in one process
  stage groups_full "$(pick 480 300)" python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --packs objects,groups
  # scenes reused for batches of one layout: at 1,024 worlds an (object, scale) group of the sample spans up to 7
  # batches (at 4,096 at most 2, so nothing repeats); every batch built anew against the reuse, in one process
  stage compile_reuse 300 python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --max-worlds $(pick 1024 72) --duration $(pick 0.05 0.01) --packs objects,groups
  stage reuse_sweep "$(pick 480 300)" python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --max-worlds $(pick 1024 72) --packs objects/fresh,objects,groups
  TRACE_DATA=$data trace_validate
}

packs_sweep() {  # all kept pairs of PACKS_DATA (default: the sample's SymOpt run) by the three packings in one process,
  # twice (the first round pays the cold compile and each world count's first build; the second is the measured one),
  # the CUDA tests of the suite, then the reuse stages of overlap_sweep (1,024 worlds)
  local data=${PACKS_DATA:-$RUNS/dgn} all=$(pick "" "--limit 2")
  stage packs_full "$(pick 900 300)" python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --packs objects,groups,object --repeat 2
  stage cuda_tests 300 python -m pytest -o addopts= -p no:cacheprovider -q \
    tests/test_validate.py::test_cuda_graph_replays_continue_the_odd_step tests/test_hand.py::test_cuda_matches_cpu \
    tests/test_energies.py::test_cuda_matches_cpu
  stage compile_reuse 300 python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --max-worlds $(pick 1024 72) --duration $(pick 0.05 0.01) --packs objects,groups
  stage reuse_sweep "$(pick 480 300)" python benchmarks/bench_validate.py --sweep "$data" --device $DEV $all \
    --max-worlds $(pick 1024 72) --packs objects/fresh,objects,groups
}

reuse_cuda() {  # a batch of the layout in flight builds a second scene on CUDA (the two rewritten in turn): every
  # batch built against the reuse, bracketed (all pairs, or REUSE_GRASPS an object; 1,024 worlds: at 60 grasps an
  # object no group of the sample spans three batches, so nothing is rewritten), and test_pack's CUDA test
  local data=${PACKS_DATA:-$RUNS/dgn} lim=$(pick "${REUSE_GRASPS:+--limit $REUSE_GRASPS}" "--limit 1")
  stage reuse_cuda "$(pick 600 300)" python benchmarks/bench_validate.py --sweep "$data" --device $DEV $lim \
    --max-worlds $(pick 1024 72) --packs groups/fresh,groups,groups/fresh
  stage cuda_test_pack 200 python -m pytest -o addopts= -p no:cacheprovider -q \
    tests/test_pack.py::test_on_cuda_a_batch_of_the_layout_in_flight_builds_a_second_scene
}

max_steps_bench() {  # SymOpt's step cap on the sample (DGN_SOURCES an object): kept pairs against time, 200 the baseline
  stage max_steps "$(pick 480 300)" python benchmarks/bench_max_steps.py --device $DEV --dexgraspnet "$DGN/dataset" \
    "$DGN/meshdata" --sources $(pick ${DGN_SOURCES:-130} 3) --caps $(pick 200,140,100,60 20,5) \
    --plot "$RES/symopt-step-cap.png" --title "$(cut -d, -f1 "$RES/gpu.txt"), $(date +%F)"
}

pairs_labels() {  # #24's labelled data from seeds made elsewhere (SEEDS_IN, default .runs/seeds, copied to $RUNS first):
  # SymOpt with the settings of docs/results.md's Text2Dir runs (SEED_SOURCES sources an object), then the part labels
  local d=$RUNS/sem_symopt
  stage symopt_seeds ${SEEDS_SYMOPT_S:-480} python -m dhagrasp_warp.symopt --grasps "$RUNS/seeds_in" --device $DEV \
    --batch-size 4096 --max-sources $(pick ${SEED_SOURCES:-6} 3) --out "$d" --no-progress --stream-objects $(pick 30 9) --skip-bad
  cp "$d/manifest.json" "$RES/manifest_sem_symopt.json" 2>/dev/null
  stage labels 300 python -m dhagrasp_warp.labels "$d" "$RUNS/sem" --device $DEV --quiet
}

learn_scale() {  # #24's data and Dir2Grasp on one GPU: the 270 demo variants seeded and paired by SymOpt,
  # labelled, split by object (demo variant codes), Dir2Grasp (full size, with and without the maps) trained on
  # every kept object of the train side (10 % of them held out to pick the epoch), predicted on the test side's
  # labelled grasps (TTA and not). D2G_VARIANTS: "name:flag ..." (default "d2g: d2g_nomaps:--no-maps")
  local n=$(pick ${SEED_VARIANTS:-30} 1) split=$RUNS/split sem=$RUNS/sem d=$RUNS/sem_symopt
  stage seed_all ${SEED_ALL_S:-300} python -m dhagrasp_warp.seed --demo-variants $n --batch-objects $(pick 27 9) \
    --batch $(pick ${SEED_BATCH:-64} 4) $(pick "" "--steps 60") --out "$RUNS/seed_all" --device $DEV
  stage symopt_seeds ${SEEDS_SYMOPT_S:-480} python -m dhagrasp_warp.symopt --grasps "$RUNS/seed_all" --device $DEV \
    --batch-size 4096 --max-sources $(pick ${SEED_SOURCES:-10} 3) --out "$d" --no-progress --stream-objects $(pick 30 9) --skip-bad
  cp "$d/manifest.json" "$RES/manifest_sem_symopt.json" 2>/dev/null
  stage labels 300 python -m dhagrasp_warp.labels "$d" "$sem" --device $DEV --quiet
  python -m dhagrasp_warp.splits --demo-variants $n --out "$split" >"$RES/split.txt" 2>&1; cp -r "$split" "$RES/split"
  python - "$d/manifest.json" "$split/test.txt" >"$RES/d2g_train.txt" <<'PY'
import json, sys
test = set(open(sys.argv[2]).read().split())
print("\n".join(o["code"] for o in json.load(open(sys.argv[1]))["objects"] if o.get("kept") and o["code"] not in test))
PY
  HELD=$(tr '\n' ' ' <"$split/test.txt"); local train=$(tr '\n' ' ' <"$RES/d2g_train.txt")
  local m=$(pick $D2G_MIN 0.05) lim=$(pick $((D2G_MIN * 60 + 120)) 300)
  for v in ${D2G_VARIANTS:-d2g: d2g_nomaps:--no-maps}; do   # name:flag, trained side by side
    stage "train_${v%%:*}" $lim python -m dhagrasp_warp.dir2grasp train "$d" --out "$RES/${v%%:*}.pt" \
      --device $DEV --epochs 2000 --max-minutes $m --objects $train --val-fraction ${VAL_FRACTION:-0.1} ${v#*:} &
  done
  wait
  local heldl=$(python -c "import sys, json; t = set(sys.argv[2].split()); print(' '.join(o['code'] for o in json.load(open(sys.argv[1]))['objects'] if o['code'] in t))" "$sem/manifest.json" "$HELD" 2>/dev/null)
  [ -n "$heldl" ] || { log "no labelled test object: no predictions"; return 0; }
  for v in d2g_tta:d2g: d2g_notta:d2g:--no-tta d2g_nomaps:d2g_nomaps:; do
    IFS=: read -r out ckpt flag <<<"$v"
    [ -e "$RES/$ckpt.pt" ] || continue
    stage "predict_$out" 600 python -m dhagrasp_warp.dir2grasp predict "$sem" --dir2grasp "$RES/$ckpt.pt" \
      --out "$RUNS/$out" --objects $heldl --device $DEV $flag ${TTA_STEPS:+--tta-steps $TTA_STEPS} &
  done
  wait
}

warm_validate() {  # Newton's and mujoco_warp's kernels compiled in the background (minutes on a fresh machine), so
  # that the timed validation stages find a warm cache; its pid in $warm (wait $warm before them)
  stage warm_validate 900 python benchmarks/bench_validate.py --device $DEV --worlds 6 --duration 0.05 \
    --mujoco-c-trials 1 &
  warm=$!
}

packs_data() {  # PACKS_DATA (kept pairs made elsewhere, carried) copied to $RUNS/packs_data before the call ends
  [ -d "${PACKS_DATA:-}" ] || { log "PACKS_DATA=DIR (a dataset of kept pairs) is not a folder: '${PACKS_DATA:-}'"
                                touch "$RES/DONE"; exit 1; }
  rm -rf "$RUNS/packs_data" && cp -r "$PACKS_DATA" "$RUNS/packs_data"
}

runs_tgz() {  # runs_tgz NAME: .runs/NAME.tgz (carried) unpacked into $RUNS, or the chain stops in one line
  tar xzf ".runs/$1.tgz" -C "$RUNS" || { log ".runs/$1.tgz missing"; touch "$RES/DONE"; exit 1; }
}

learn_data() {  # .runs/learn_data.tgz (sem_symopt/, sem/, t2d_pred/, split/, d2g_train.txt) into $RUNS: TRAIN, HELD, D2G_TRAIN
  runs_tgz learn_data
  TRAIN=$(tr '\n' ' ' <"$RUNS/split/train.txt"); HELD=$(tr '\n' ' ' <"$RUNS/split/test.txt")
  D2G_TRAIN=${D2G_TRAIN:-$RUNS/d2g_train.txt}
}

keep_dgn() {  # each device call refreshes the working tree and drops ignored paths it does not carry (.dgn): a copy
  # of DGN outside it for the stages that run after the first call has ended (DGN=/tmp/dgn already: kept as it is)
  [ -d "$DGN" ] || return 0
  [ "$(realpath "$DGN")" = /tmp/dgn ] || { rm -rf /tmp/dgn && cp -r "$DGN" /tmp/dgn; }
  DGN=/tmp/dgn
}

begin() {  # begin MODULES: the packages the stages need (the learned stages need no Newton)
  rm -f "$RES/DONE"
  # a machine taken back between the staging calls comes back bare: stop at once, not per stage
  python -c "import $1, dhagrasp_warp.kernels" 2>"$RES/imports.txt" || { log "imports failed"; touch "$RES/DONE"; exit 1; }
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader >"$RES/gpu.txt" 2>&1
}

case "$1" in
  all)
    begin warp,newton
    keep_dgn
    # Newton / mujoco_warp kernels compile for minutes on a fresh machine: do it beside the
    # demo SymOpt run (CPU-bound compiler vs GPU-bound SymOpt), so bench_validate finds a warm cache.
    warm_validate   # in the background: $warm
    stage_symopt_demo   # the training data of `learned`
    wait $warm
    validate_bench
    ( learned ) &   # untimed from here on: training beside the Table II sweeps
    stage_symopt_dgn; table2
    wait
    symopt_bench; kernel_bench; seed_bench   # timed again, alone on the GPU (figures exist from earlier runs)
    log "all done"; touch "$RES/DONE" ;;
  fidelity)
    begin warp,newton
    keep_dgn
    fidelity
    log "fidelity done"
    throughput
    log "throughput done"; touch "$RES/DONE" ;;
  throughput_only)   # the throughput benchmarks alone: SymOpt on the sample first (their input), then throughput()
    begin warp,newton
    keep_dgn
    symopt_real
    throughput
    log "throughput done"; touch "$RES/DONE" ;;
  symopt_only)   # SymOpt's throughput alone (no Newton compile): the sample and the demo set, then bench_symopt --job
    begin warp
    keep_dgn
    symopt_real
    symopt_job
    log "symopt done"; touch "$RES/DONE" ;;
  measure)   # the sample's SymOpt (stage_seconds) and seeding at scale while Newton compiles, then the sweep, then the rest
    begin warp,newton
    keep_dgn
    warm_validate   # in the background: $warm
    step_bench
    symopt_sample
    seed_batched_bench
    wait $warm
    stage bench_validate_sweep "$(pick 420 300)" python benchmarks/bench_validate.py --sweep "$RUNS/dgn" --device $DEV \
      --limit $(pick ${SWEEP_GRASPS:-100} 1) --packs object,objects/serial,objects
    seed_all
    seed_scale_symopt
    log "measure done"; touch "$RES/DONE" ;;
  ab)   # ab_symopt: an earlier version (BASE_SITE) against this one on the sample's and the demo set's SymOpt
    begin warp
    keep_dgn
    ab_symopt
    log "ab done"; touch "$RES/DONE" ;;
  stream_vs)   # stream_vs_objects: the sample's SymOpt as one stream and object by object, compared
    begin warp
    keep_dgn
    stream_vs_objects
    log "stream_vs done"; touch "$RES/DONE" ;;
  invariance)   # a pair's step in any batch (invariance_bench, both versions), the stream against the per-object path
    # (stream_vs_objects), then ab_symopt (BASE_SITE) when there is time
    begin warp
    keep_dgn
    invariance_bench
    stream_vs_objects
    ab_symopt
    log "invariance done"; touch "$RES/DONE" ;;
  profile)   # profile_symopt: where SymOpt's wall time goes (cProfile of the sample's and the demo set's runs)
    begin warp
    keep_dgn
    profile_symopt
    log "profile done"; touch "$RES/DONE" ;;
  quick)   # the least that says where SymOpt's GPU time goes: the step (bench_step), then the sample's SymOpt
    begin warp
    keep_dgn
    step_bench
    symopt_sample
    log "quick done"; touch "$RES/DONE" ;;
  checks)  # a pair's step in any batch (invariance_bench), the sample's SymOpt with this version's full check (its
    # stage_seconds), Table II's sweep of its kept pairs packed across objects against one model per object and
    # scale (Newton compiling beside the SymOpt stages), the full check's grid steps and its stop at the
    # threshold (full_grids), then the step at 64 to 4,096 pairs (step_sizes)
    begin warp,newton
    keep_dgn
    warm_validate   # in the background: $warm
    invariance_bench
    symopt_sample
    wait $warm
    sweep_packs
    GRID_DATA=${GRID_DATA:-$RUNS/dgn} full_grids   # the kept pairs of the SymOpt run just made
    step_sizes
    log "checks done"; touch "$RES/DONE" ;;
  levers)   # the sample's SymOpt (its kept pairs: the sweep's input; Newton compiling beside), where a validation
    # step goes (trace_validate), then the step's levers against the default settings (validate_levers)
    begin warp,newton
    keep_dgn
    warm_validate   # in the background: $warm
    symopt_sample
    wait $warm
    trace_validate
    validate_levers
    log "levers done"; touch "$RES/DONE" ;;
  reuse)   # reuse_cuda on kept pairs made elsewhere (PACKS_DATA, copied first)
    begin warp,newton
    packs_data
    PACKS_DATA=$RUNS/packs_data reuse_cuda
    log "reuse done"; touch "$RES/DONE" ;;
  contacts)   # contacts_sweep on kept pairs made elsewhere (PACKS_DATA, copied first)
    begin warp,newton
    packs_data
    contacts_sweep "$RUNS/packs_data"
    log "contacts done"; touch "$RES/DONE" ;;
  graph)   # step_graph alone (no Newton: nothing compiles beside the latency it measures)
    begin warp
    keep_dgn
    step_graph
    log "graph done"; touch "$RES/DONE" ;;
  stall_e2e)   # step_graph, step_profile, then stall_cli (the CLI end to end), then the refinement's step count
    # (no Newton)
    begin warp
    keep_dgn
    step_graph
    step_profile 4096
    stall_cli
    refine_steps_sweep 50,25,12,50
    log "stall_e2e done"; touch "$RES/DONE" ;;
  stream_fix)   # the CUDA tests of the wrappers' stream, step_graph, then stream_ab (BASE_SITE) (no Newton)
    begin warp
    keep_dgn
    [ "$S" = 1 ] || stage cuda_tests 300 python -m pytest -o addopts= -p no:cacheprovider -q tests/test_energies.py -k "stream or cuda"
    step_graph   # (GRAPH_PARTS="": the whole step alone)
    stream_ab
    log "stream_fix done"; touch "$RES/DONE" ;;
  grid_e2e)   # step_grids; the step by BASE_OLD (an earlier version, installed apart) and this one (stream_ab); then
    # ab_symopt against BASE_SITE (the version just before the change) on the sample with every source and the demo set
    begin warp
    keep_dgn
    step_grids
    [ -n "${BASE_OLD:-}" ] && BASE_SITE=$BASE_OLD AB_PAIRS=${AB_PAIRS:-4096} stream_ab
    DGN_SOURCES=${DGN_SOURCES:-1000} FULL_CHECKS=0 ab_symopt
    log "grid_e2e done"; touch "$RES/DONE" ;;
  balance_e2e)   # hand_cli (BASE_SITE: the version before the balance's HiGHS model), step_hand_grids, and the
    # demo set's SymOpt under cProfile
    begin warp
    keep_dgn
    [ -n "${BASE_SITE:-}" ] || { log "balance_e2e needs BASE_SITE"; touch "$RES/DONE"; exit 1; }
    hand_cli
    step_hand_grids
    PROFILE_DGN=0 profile_symopt   # the demo set's SymOpt under cProfile: where its latency goes
    log "balance_e2e done"; touch "$RES/DONE" ;;
  hand_e2e)   # step_hand_grids (HAND_STEPS=0: not), then hand_cli (no Newton)
    begin warp
    keep_dgn
    [ "${HAND_STEPS:-1}" = 1 ] && step_hand_grids
    hand_cli
    log "hand_e2e done"; touch "$RES/DONE" ;;
  stall)   # step_graph, then stall_sweep (no Newton)
    begin warp
    keep_dgn
    step_graph
    stall_sweep
    log "stall done"; touch "$RES/DONE" ;;
  real_job)   # the real job at its size: Newton compiling in the background while SymOpt's step is timed as a CUDA
    # graph and the sample's SymOpt runs with every source, then real_size_sweep (PACKS_DATA, REPEAT)
    begin warp,newton
    packs_data
    keep_dgn
    warm_validate
    step_graph
    real_job_symopt
    wait $warm
    real_size_sweep "$RUNS/packs_data"
    log "real_job done"; touch "$RES/DONE" ;;
  real_size)   # real_size_sweep on kept pairs made elsewhere (PACKS_DATA), Newton compiling first
    begin warp,newton
    packs_data
    warm_validate; wait $warm
    real_size_sweep "$RUNS/packs_data"
    log "real_size done"; touch "$RES/DONE" ;;
  full_contacts)   # d2g_full (.runs/full_data.tgz) while Newton compiles beside, then contacts_sweep (PACKS_DATA)
    begin warp,newton
    packs_data
    full_data
    warm_validate   # in the background; d2g_full's wait ends it before the timed sweep
    d2g_full
    contacts_sweep "$RUNS/packs_data"
    log "full_contacts done"; touch "$RES/DONE" ;;
  d2g_reuse)   # d2g_scale on .runs/learn_data.tgz (as d2g_only) while Newton compiles beside, then reuse_cuda (PACKS_DATA)
    begin warp,newton
    packs_data
    learn_data
    warm_validate   # in the background; d2g_scale's wait ends it before the timed reuse stages
    d2g_scale
    PACKS_DATA=$RUNS/packs_data reuse_cuda
    log "d2g_reuse done"; touch "$RES/DONE" ;;
  packs)   # packs_sweep on kept pairs made elsewhere (PACKS_DATA, e.g. .runs/dgn carried; copied first)
    begin warp,newton
    packs_data
    PACKS_DATA=$RUNS/packs_data packs_sweep
    log "packs done"; touch "$RES/DONE" ;;
  overlap)   # overlap_sweep on kept pairs made elsewhere (OVERLAP_DATA, e.g. .runs/dgn carried; copied first)
    begin warp,newton
    [ -d "${OVERLAP_DATA:-}" ] && { rm -rf "$RUNS/overlap_data" && cp -r "$OVERLAP_DATA" "$RUNS/overlap_data"; }
    keep_dgn   # before the first call ends: the working tree's .dgn is gone after it
    OVERLAP_DATA=$RUNS/overlap_data overlap_sweep
    max_steps_bench
    log "overlap done"; touch "$RES/DONE" ;;
  short)   # no Newton (no compile): the SymOpt step, the sample's SymOpt, batched seeding, then the seeds at scale
    begin warp
    keep_dgn
    step_bench
    symopt_sample
    seed_batched_bench
    seed_all
    seed_scale_symopt
    log "short done"; touch "$RES/DONE" ;;
  scale)   # SymOpt on the real job (stage_seconds), seeding many objects in one batch, SymOpt on those seeds, bench_symopt --job
    begin warp
    keep_dgn
    symopt_sample
    seed_scale
    symopt_demo_set
    symopt_job
    log "scale done"; touch "$RES/DONE" ;;
  d2g_only)   # bench_step alone on the GPU, then d2g_scale on .runs/learn_data.tgz (sem_symopt, sem, t2d_pred, split/, d2g_train.txt)
    begin warp,trimesh
    keep_dgn
    learn_data
    [ "${STEP:-1}" = 1 ] && step_bench        # STEP=0: without bench_step (a short device budget)
    [ "${SAMPLE:-0}" = 1 ] && symopt_sample   # SAMPLE=1: the sample's SymOpt (timed) before the training
    d2g_scale
    log "d2g done"; touch "$RES/DONE" ;;
  pairs_only)   # pairs_labels: SymOpt and the part labels of seeds made elsewhere (SEEDS_IN); collect brings back
    # runs_sem_symopt.tgz and runs_sem.tgz
    begin warp,trimesh
    rm -rf "$RUNS/seeds_in" && cp -r "${SEEDS_IN:-.runs/seeds}" "$RUNS/seeds_in"   # before the call ends (see `all`)
    pairs_labels
    log "pairs_only done"; touch "$RES/DONE" ;;
  learn)   # the sample's SymOpt (#22's figure, DGN_SOURCES), then learn_scale (#24's data and Dir2Grasp)
    begin warp,trimesh
    keep_dgn
    [ "${SAMPLE:-1}" = 1 ] && symopt_sample
    learn_scale
    log "learn done"; touch "$RES/DONE" ;;
  learned_only)
    begin warp,trimesh
    [ -d .runs/symopt ] || { log ".runs/symopt missing: make it first (this file's header)"; touch "$RES/DONE"; exit 1; }
    cp -r .runs/. "$RUNS/"   # before the first call ends (later calls drop ignored paths not carried)
    # the Dir2Grasp epoch time alone on the GPU (the trainings of `learned` share it)
    stage time_d2g 400 python -m dhagrasp_warp.dir2grasp train "$RUNS/symopt" --out "$RES/time_d2g.pt" \
      --device $DEV --epochs $(pick 2 1) --objects $TRAIN $(pick "" "--max-minutes 0.05")
    learned
    log "learned done"; touch "$RES/DONE" ;;
  collect)
    end=$((SECONDS + ${2:-540}))
    while [ ! -e "$RES/DONE" ] && [ $SECONDS -lt $end ]; do sleep 5; done
    cp -r "$RUNS/dgn_symopt/manifest.json" "$RES/dgn_symopt_manifest.json" 2>/dev/null
    cp -r "$RUNS/symopt/manifest.json" "$RES/symopt_manifest.json" 2>/dev/null
    tar czf "${OUT:-/tmp/out}/res.tgz" --exclude='*.pt' -C "$RES" .   # checkpoints (~18 MB) apart:
    (cd "$RUNS" && ls -d t2d_pred d2g_* full 2>/dev/null | tar czf "${OUT:-/tmp/out}/preds.tgz" -T -)
    for d in dgn demo seed_all sem_symopt sem; do   # the datasets, for the full-mesh check and training elsewhere
      [ -d "$RUNS/$d" ] && tar czf "${OUT:-/tmp/out}/runs_$d.tgz" -C "$RUNS" "$d"
    done
    # without the resume states (15 MB each), in parts: 16 MiB a file comes back; cat models.part.* | tar x
    (cd "$RES" && find . -name '*.pt' ! -name '*resume.pt' | tar cf - -T - | split -b 15M - "${OUT:-/tmp/out}/models.part.")
    ls -la "${OUT:-/tmp/out}"
    cat "$RES/log.txt"; for f in "$RES"/*.txt; do echo "== $f"; tail -n 15 "$f"; done ;;
  *) "$1" ;;
esac
