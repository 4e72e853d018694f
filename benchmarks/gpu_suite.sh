#!/usr/bin/env bash
# Every GPU figure of the README in one device call (the device tool allows one command per call):
#   bash benchmarks/gpu_suite.sh [STEP ...]   (default: all steps; results land in benchmarks/results/)
# Steps: train train64k env learn dp ablate ablate_full mjx compare (default: the ones without digits
# or _full). Each step has its own time limit, so one slow
# step cannot eat the others; a step whose script is absent is skipped.
set -u
cd "$(dirname "$0")/.."  # the repository root: the scripts run as modules of the benchmarks package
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
    *) echo "unknown step $s" ;;
  esac
done
