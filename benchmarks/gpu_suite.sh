#!/usr/bin/env bash
# Every GPU figure of the README in one device call (the device tool allows one command per call):
#   bash benchmarks/gpu_suite.sh [STEP ...]   (default: all steps; results land in benchmarks/results/)
# Steps: train train64k env learn dp ablate ablate_full mjx compare issue22 issue16 issue16b issue16c issue16d issue16e issue16h issue16i issue16j issue16k issue17g issue17h issue17i issue17j issue16m (default: the ones without
# digits or _full). Each step has its own time limit, so one slow
# step cannot eat the others; a step whose script is absent is skipped.
#   issue22 (~8 min): env steps/s with the rays cast against the boxes in reach (sensors.NEAR_BOXES,
#   the default) and against every box (JAXNAV_NEAR_BOXES=0, as before), thesis-250 and maze, same
#   card, side by side; NNQL training memory (XLA's account, per robot) up to the largest N that
#   fits, and timed where it fits; benchmarks.peers --skip-train if jaxmarl is installed.
set -u
cd "$(dirname "$0")/.."  # the repository root: the scripts run as modules of the benchmarks package
# Wheels carried in .whl/ (the device image lacks tyro and the peers): installed into /tmp/site, on
# PYTHONPATH (the image's site-packages may not be writable: a plain `pip install` failed there).
wheels() { local w=(); for n in "$@"; do w+=(.whl/$n-*.whl); done; ls "${w[@]}" >/dev/null 2>&1 || return 1
  python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "${w[@]}" \
    2>&1 | grep -v -i warn | tail -2; export PYTHONPATH=/tmp/site${PYTHONPATH:+:$PYTHONPATH}; }
python3 -c "import tyro" >/dev/null 2>&1 || wheels tyro docstring_parser typeguard || echo "=== tyro missing: train.py steps will fail"
export PYTHONUNBUFFERED=1
steps=("$@")
[ ${#steps[@]} -eq 0 ] && steps=(train env learn dp ablate mjx compare)
run() { local limit=$1; shift; echo "=== $* (limit ${limit}s)"; timeout "$limit" "$@" 2>&1 | grep -v -i "warning" ; echo "=== rc ${PIPESTATUS[0]}"; }
for s in "${steps[@]}"; do
  case $s in
    train) run 150 python3 -m benchmarks.train_throughput --n-envs 4096 16384 65536 --steps 100 --repeats 3 \
             --variant default: --variant online:replay_capacity=0 ;;
    train64k) run 90 python3 -m benchmarks.train_throughput --n-envs 65536 --steps 100 --repeats 3 --no-env-only \
             --name train_throughput_hidden64 ;;
    env) run 150 python3 -m benchmarks.env_throughput --raycast boxes --collision both --n-envs 16384 65536 262144 ;;
    learn) run 120 python3 -m benchmarks.nnql_learning ;;
    dp) [ -f benchmarks/dp_throughput.py ] && run 90 python3 -m benchmarks.dp_throughput --batch-sizes 1 32 128 512 ;;
    ablate) run 180 python3 -m benchmarks.ablations --quick ;;
    ablate_full)  # the 12 variants as 4 processes side by side (compile is most of it), then one
      # table from exactly these 4 parts (abl_p1..abl_p4, overwritten on each run)
      tag=$(python3 -c 'from benchmarks import common; print(common.device_tag())')
      i=0; for part in "baseline epsilon_greedy online_updates" "no_safe_rule thesis_reward obs16" \
                       "actions5 hidden8 relu" "target_network double_q noise"; do
        i=$((i + 1)); XLA_PYTHON_CLIENT_MEM_FRACTION=0.2 run 240 python3 -m benchmarks.ablations --only $part \
          --name "abl_p$i" > "/tmp/abl_p$i.log" &
      done; wait; cat /tmp/abl_p?.log
      run 60 python3 -m benchmarks.ablations --merge benchmarks/results/abl_p{1,2,3,4}_"$tag".json --name ablations ;;
    mjx) [ -f benchmarks/mjx_throughput.py ] && run 120 python3 -m benchmarks.mjx_throughput ;;
    compare) [ -f benchmarks/compare_ch6.py ] && run 240 python3 -m benchmarks.compare_ch6 ;;
    issue22)
      env22() {  # LIMIT PROFILE TAG [VAR=VALUE ...]: one env_throughput run, its own result files
        local limit=$1 prof=$2 tag=$3; shift 3
        run "$limit" env "$@" python3 -m benchmarks.env_throughput --profile "$prof" --raycast boxes \
          --n-envs 4096 65536 262144 --steps 100 --repeats 3 --map-pool 4096 --name "env_throughput_issue22_${prof}_${tag}"
      }
      env22 80 thesis-250 near
      env22 80 thesis-250 all JAXNAV_NEAR_BOXES=0
      run 60 python3 -m benchmarks.train_throughput --n-envs 131072 262144 524288 1048576 --memory-only --no-env-only \
        --name train_memory_issue22
      run 100 python3 -m benchmarks.train_throughput --n-envs 65536 262144 --steps 20 --repeats 2 --no-env-only \
        --name train_throughput_issue22
      if [ -n "${ISSUE22_MAZE:-}" ]; then env22 45 maze near; env22 45 maze all JAXNAV_NEAR_BOXES=0; fi
      run 120 python3 -m benchmarks.step_profile --n-envs 4096 65536 262144 --name step_profile_issue22
      # the peers (not on the device image): wheels carried in .whl/ (pip download --no-deps jaxmarl==0.2.0 jaxtyping wadler_lindig)
      wheels jaxmarl jaxtyping wadler_lindig
      if [ -f benchmarks/peers.py ] && python3 -c "import jaxmarl" >/dev/null 2>&1; then
        run 90 python3 -m benchmarks.peers --skip-train --n-envs 4096 65536 --repeats 3 --jaxnav-profiles thesis-250 small \
          --no-jaxmarl-step --name peers_issue22
      else
        echo "=== peers skipped: benchmarks/peers.py needs jaxmarl (pip install -e '.[bench]'), not installed here"
      fi
      # the device tool brings back only what is under $OUT: the result files of this step go there too
      # (one tar: the tool returns at most 8 files)
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue22.tar" benchmarks/results/*issue22*; fi ;;
    issue16)  # the belief step beside the plain one; the generalist (python train.py) and the reactive
      # preset trained and evaluated on every family (learner rows; the planners' rows are CPU figures)
      run 75 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes --wrap none belief plan guided \
        --n-envs 4096 16384 65536 --steps 50 --repeats 2 --map-pool 4096 --name env_throughput_issue16
      R16=${RUNS16:-/tmp/runs16}
      run 200 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress ${GEN_ARGS:-}
      run 60 python3 train.py --preset reactive --runs-dir "$R16" --run-name reactive --overwrite --no-progress
      run 200 python3 -m benchmarks.generalization --run "$R16/generalist" "$R16/reactive" --variant "" shield=false \
        --methods learner --maps ${MAPS16:-200} --name generalization_learners_issue16
      run 45 python3 eval.py "$R16/generalist" --env rooms --n-maps 16 --batch 16 --fig-runs 4 --out "$R16/eval_rooms"
      if [ -n "${OUT:-}" ]; then mkdir -p "$OUT/results" && cp benchmarks/results/*issue16* "$OUT/results/" 2>/dev/null
        cp "$R16"/eval_rooms/*.png "$OUT/results/" 2>/dev/null; cp "$R16"/generalist/metrics.jsonl "$OUT/results/generalist_metrics.jsonl"
        cp "$R16"/generalist/config.json "$OUT/results/generalist_config.json"; fi ;;
    issue16b)  # this round's belief route: the generalist retrained (8,192 robots x 3,000 updates), the
      # belief planner's path statistics behind every family's max_steps (1,000 maps, episodes of up to
      # 2 x max_steps), and the generalist and the belief planner on every family (200 maps)
      R16=${RUNS16:-/tmp/runs16b}
      run 200 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress \
        --nnql.n-envs 8192 --nnql.num-updates 3000 --chunk 500
      run 330 python3 -m benchmarks.family_stats --planner belief --maps 1000 --cap 2 --batch 1000 --save
      run 600 python3 -m benchmarks.generalization --run "$R16/generalist" --methods learner belief_planner \
        --maps ${MAPS16:-200} --name generalization_issue16b
      if [ -n "${OUT:-}" ]; then mkdir -p "$OUT/results" && cp benchmarks/results/*belief_path_stats* \
        benchmarks/results/*issue16b* "$OUT/results/" 2>/dev/null; fi ;;
    issue16c)  # this round: the belief step beside the plain one (thesis-250 and the mixed training
      # batch); the default run (python train.py) timed on the card; and 1,000 held-out maps per family
      # for the checkpoint given as CKPT16 (default: the README's CPU-trained one, carried) and the
      # belief planner, hardest families first, saved after every family
      R16=${RUNS16:-/tmp/runs16c}
      for prof in thesis-250 mixed; do
        run 80 python3 -m benchmarks.env_throughput --profile "$prof" --raycast boxes --wrap none guided \
          --n-envs 4096 16384 65536 --steps 50 --repeats 2 --map-pool 4096 --name "env_throughput_issue16c_$prof"
      done
      start=$SECONDS
      run 170 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress
      echo "=== python train.py wall s (process, with imports and compile): $((SECONDS - start))"
      cp "$R16"/generalist/metrics.jsonl benchmarks/results/issue16c_train_metrics_gpu.jsonl 2>/dev/null
      run ${GEN16_LIMIT:-280} python3 -m benchmarks.generalization --run "${CKPT16:-$R16/generalist}" \
        --methods learner belief_planner --maps ${MAPS16:-1000} --families rooms-250 clutter rooms halls maze \
        serpentine traps thesis-250 thesis-250-dynamic traps-250 serpentine-250 clutter-250 --name generalization_issue16c
      if [ -n "${OUT:-}" ]; then mkdir -p "$OUT/results" && cp benchmarks/results/*issue16c* "$OUT/results/" 2>/dev/null; fi ;;
    issue16d)  # one call for both issues when the device is scarce (~590 s): issue16c trimmed (the belief
      # step, the default run timed, 1,000 maps on the four hardest families), then issue 22's step
      # profile and training memory; the results as one tar (the tool returns at most 8 files)
      R16=${RUNS16:-/tmp/runs16d}
      run 70 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes --wrap none guided \
        --n-envs 4096 16384 65536 --steps 50 --repeats 2 --map-pool 4096 --name env_throughput_issue16d_thesis-250
      start=$SECONDS
      run 150 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress
      echo "=== python train.py wall s (process, with imports and compile): $((SECONDS - start))"
      cp "$R16"/generalist/metrics.jsonl benchmarks/results/issue16d_train_metrics_gpu.jsonl 2>/dev/null
      run 180 python3 -m benchmarks.generalization --run "${CKPT16:-$R16/generalist}" --methods learner belief_planner \
        --maps ${MAPS16:-1000} --families clutter rooms halls rooms-250 --name generalization_issue16d
      run 80 python3 -m benchmarks.step_profile --n-envs 4096 65536 262144 --name step_profile_issue22
      run 50 python3 -m benchmarks.train_throughput --n-envs 65536 131072 262144 --memory-only --no-env-only \
        --name train_memory_issue22
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue16d.tar" benchmarks/results/*issue16d* \
        benchmarks/results/*issue22* 2>/dev/null; fi ;;
    issue16e)  # the second call beside issue16d: 1,000 held-out maps on the other eight families (the
      # checkpoint CKPT16 and the belief planner), then issue 22's near-box vs all-box env rows and the peers
      run ${GEN16_LIMIT:-300} python3 -m benchmarks.generalization --run "${CKPT16:-/tmp/runs16d/generalist}" \
        --methods learner belief_planner --maps ${MAPS16:-1000} --families maze traps serpentine thesis-250 \
        thesis-250-dynamic traps-250 clutter-250 serpentine-250 --name generalization_issue16e
      run 70 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes --n-envs 4096 65536 262144 \
        --steps 100 --repeats 3 --map-pool 4096 --name env_throughput_issue22_thesis-250_near
      run 70 env JAXNAV_NEAR_BOXES=0 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes \
        --n-envs 4096 65536 262144 --steps 100 --repeats 3 --map-pool 4096 --name env_throughput_issue22_thesis-250_all
      wheels jaxmarl jaxtyping wadler_lindig
      python3 -c "import jaxmarl" >/dev/null 2>&1 && run 80 python3 -m benchmarks.peers --skip-train --n-envs 4096 65536 \
        --repeats 3 --jaxnav-profiles thesis-250 small --no-jaxmarl-step --name peers_issue22
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue16e.tar" benchmarks/results/*issue16e* \
        benchmarks/results/*issue22* 2>/dev/null; fi ;;
    issue16h)  # this round (~560 s): the belief planner's paths on 1,000 maps of every family (episodes of up
      # to 2 x max_steps) behind each family's max_steps; the guided step at larger N; the default run timed
      run 300 python3 -m benchmarks.family_stats --planner belief --maps 1000 --cap 2 --batch 1000 --save \
        --profiles halls rooms maze traps serpentine clutter thesis-250 thesis-250-dynamic traps-250 clutter-250 \
        rooms-250 serpentine-250 --name belief_path_stats_issue16h
      run 110 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes --wrap guided \
        --n-envs 16384 65536 --steps 20 --repeats 2 --map-pool 4096 --name env_throughput_issue16h_guided
      R16=${RUNS16:-/tmp/runs16h}; start=$SECONDS
      run 140 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress
      echo "=== python train.py wall s (process, with imports and compile): $((SECONDS - start))"
      cp "$R16"/generalist/metrics.jsonl benchmarks/results/issue16h_train_metrics_gpu.jsonl 2>/dev/null
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue16h.tar" benchmarks/results/*issue16h* 2>/dev/null; fi ;;
    issue16i)  # the short call when the device is scarce (~330 s): the guided step at larger N, the default
      # run timed on the card, issue 22's peers rows
      run 100 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes --wrap guided \
        --n-envs 16384 65536 --steps 20 --repeats 2 --map-pool 4096 --name env_throughput_issue16i_guided
      R16=${RUNS16:-/tmp/runs16i}; start=$SECONDS
      run 130 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress
      echo "=== python train.py wall s (process, with imports and compile): $((SECONDS - start))"
      cp "$R16"/generalist/metrics.jsonl benchmarks/results/issue16i_train_metrics_gpu.jsonl 2>/dev/null
      wheels jaxmarl jaxtyping wadler_lindig
      python3 -c "import jaxmarl" >/dev/null 2>&1 && run 90 python3 -m benchmarks.peers --skip-train --n-envs 4096 65536 \
        --repeats 3 --jaxnav-profiles thesis-250 small --no-jaxmarl-step --name peers_issue22
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue16i.tar" benchmarks/results/*issue16i* \
        benchmarks/results/*peers_issue22* 2>/dev/null; fi ;;
    issue17g)  # (~480 s) issue 17 on the card: particle-filter throughput (target >= 1 G particle-updates/s),
      # the full-size unknown-start table with 65,536 particles; issue 22: the env step at 0.5-1 M robots, peers rows
      run 100 python3 -m benchmarks.localization --env maze-small --rules --throughput-robots 1024 --particles 1024 \
        --filters rays field --name localization_throughput_issue17g_1024x1024
      run 100 python3 -m benchmarks.localization --env maze-small --rules --throughput-robots 4096 --particles 4096 \
        --filters field --name localization_throughput_issue17g_4096x4096
      run 150 python3 -m benchmarks.localization --full-size --families rooms halls maze thesis-250 --maps 128 \
        --pf-particles 65536 --pf-pool 16 --pf-inject-pool 16384 --name localization_fullsize_issue17g
      run 70 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes --n-envs 524288 1048576 \
        --steps 50 --repeats 2 --map-pool 4096 --name env_throughput_issue17g_1M
      wheels jaxmarl jaxtyping wadler_lindig
      python3 -c "import jaxmarl" >/dev/null 2>&1 && run 60 python3 -m benchmarks.peers --skip-train --n-envs 4096 65536 \
        --repeats 3 --jaxnav-profiles thesis-250 small --no-jaxmarl-step --name peers_issue22
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue17g.tar" benchmarks/results/*issue17g* \
        benchmarks/results/*peers_issue22* 2>/dev/null; fi ;;
    issue17h)  # (~460 s) issue 17 on the card: pf_mode from an unknown start on 256 held-out maps of rooms, halls
      # and maze (eval.py's defaults: 16,384 particles a robot, the histogram proposal) beside the VI oracle with the true pose on the same maps; the
      # filter's throughput at 1,024 robots x 1,024 particles
      tag=$(python3 -c 'from benchmarks import common; print(common.device_tag())')
      for f in rooms halls maze; do
        run 120 python3 eval.py --planner pf_mode --env "$f" --localize uniform --n-maps 256 --no-round-trip --out "/tmp/ev17h/$f"
        cp "/tmp/ev17h/$f/report.md" "benchmarks/results/eval_pf_mode_${f}_256maps_issue17h_$tag.md" 2>/dev/null
        cp "/tmp/ev17h/$f/eval.json" "benchmarks/results/eval_pf_mode_${f}_256maps_issue17h_$tag.json" 2>/dev/null
      done
      run 50 python3 eval.py --planner value_iteration --env rooms --env halls --env maze --n-maps 256 --no-round-trip \
        --out /tmp/ev17h/vi
      cp /tmp/ev17h/vi/report.md "benchmarks/results/eval_vi_256maps_issue17h_$tag.md" 2>/dev/null
      run 50 python3 -m benchmarks.localization --env maze-small --rules --throughput-robots 1024 --particles 1024 \
        --filters rays field --name localization_throughput_issue17h_1024x1024
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue17h.tar" benchmarks/results/*issue17h* 2>/dev/null; fi ;;
    issue16m)  # the one call when the device budget allows one (~550 s): issue16k (issue 16's missing 1,000-map
      # rows, the filter's throughput), the default run timed on the card, pf_mode on 256 held-out halls maps
      CKPT16=${CKPT16:-ckpt/default_halls} bash "$0" issue16k
      R16=${RUNS16:-/tmp/runs16m}; start=$SECONDS
      run 120 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress
      echo "=== python train.py wall s (process, with imports and compile): $((SECONDS - start))"
      cp "$R16"/generalist/metrics.jsonl benchmarks/results/issue16m_train_metrics_gpu.jsonl 2>/dev/null
      tag=$(python3 -c 'from benchmarks import common; print(common.device_tag())')
      run 90 python3 eval.py --planner pf_mode --env halls --localize uniform --n-maps 256 --no-round-trip --out /tmp/ev16m
      cp /tmp/ev16m/report.md "benchmarks/results/eval_pf_mode_halls_256maps_issue16m_$tag.md" 2>/dev/null
      cp /tmp/ev16m/eval.json "benchmarks/results/eval_pf_mode_halls_256maps_issue16m_$tag.json" 2>/dev/null
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue16m.tar" benchmarks/results/*issue16m* 2>/dev/null; fi ;;
    issue17i)  # (~420 s) issue 17: the exact histogram filter beside the pf_mode navigator's particles on the same
      # paths (benchmarks.localization_bound: which part of the unknown-start gap is the readings', which the filter's);
      # issue 19: the thesis preset with 1,024 robots (benchmarks.thesis_run --n-envs 1024, 2 seeds)
      run 260 python3 -m benchmarks.localization_bound --families halls rooms maze --maps 64 --batch 32 --steps 400 \
        --cell-factor 2 --name localization_bound_issue17i
      run 300 python3 -m benchmarks.thesis_run --n-envs 1024 --seeds 2 --name thesis_run_n1024_issue17i
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue17i.tar" benchmarks/results/*issue17i* 2>/dev/null; fi ;;
    issue17j)  # (~300 s) issue 17: pf_mode on 256 held-out thesis-250 maps from an unknown start with each proposal
      # (the 250 m maps get the readings' under "auto"; is the histogram worth its cost there?)
      tag=$(python3 -c 'from benchmarks import common; print(common.device_tag())')
      for pr in readings histogram; do
        run 140 python3 eval.py --planner pf_mode --env thesis-250 --localize uniform --proposal "$pr" --n-maps 256 --batch 64 \
          --no-round-trip --out "/tmp/ev17j/$pr"
        cp "/tmp/ev17j/$pr/report.md" "benchmarks/results/eval_pf_mode_thesis-250_${pr}_256maps_issue17j_$tag.md" 2>/dev/null
        cp "/tmp/ev17j/$pr/eval.json" "benchmarks/results/eval_pf_mode_thesis-250_${pr}_256maps_issue17j_$tag.json" 2>/dev/null
      done
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_issue17j.tar" benchmarks/results/*issue17j* 2>/dev/null; fi ;;
    issue16j|issue16k)  # issue16k, the shortest call (~340 s): issue 16's missing 1,000-map rows (the learner and the
      # belief planner on rooms-250 and serpentine-250, the planner on clutter-250; the checkpoint in ckpt/default_halls)
      # and issue 17's filter throughput; issue16j (~520 s) adds the guided step at larger N and the default run timed
      CK=${CKPT16:-ckpt/default_halls}
      run 230 python3 -m benchmarks.generalization --run "$CK" --methods learner belief_planner --maps 1000 \
        --families rooms-250 serpentine-250 --name "generalization_${s}_250m_1000maps"
      run 60 python3 -m benchmarks.generalization --methods belief_planner --maps 1000 --families clutter-250 \
        --name "generalization_${s}_clutter250_planner_1000maps"
      run 50 python3 -m benchmarks.localization --env maze-small --rules --throughput-robots 1024 --particles 1024 \
        --filters rays field --name "localization_throughput_${s}_1024x1024"
      if [ "$s" = issue16j ]; then
        run 60 python3 -m benchmarks.env_throughput --profile thesis-250 --raycast boxes --wrap guided \
          --n-envs 65536 --steps 20 --repeats 2 --map-pool 4096 --name env_throughput_issue16j_guided
        R16=${RUNS16:-/tmp/runs16j}; start=$SECONDS
        run 120 python3 train.py --runs-dir "$R16" --run-name generalist --overwrite --no-progress
        echo "=== python train.py wall s (process, with imports and compile): $((SECONDS - start))"
        cp "$R16"/generalist/metrics.jsonl benchmarks/results/issue16j_train_metrics_gpu.jsonl 2>/dev/null
      fi
      if [ -n "${OUT:-}" ]; then tar -cf "$OUT/results_$s.tar" benchmarks/results/*"$s"* 2>/dev/null; fi ;;
    *) echo "unknown step $s" ;;
  esac
done
